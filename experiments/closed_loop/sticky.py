"""Does the learned pilot need the rules' hysteresis? Flies a trained run over the 200 tune
scenes with a bonus on the log-probability of the action it flew last (0: the greedy policy
of `jaxnav.rollout.policies.learned_policy`), one row per bonus.

  python experiments/closed_loop/sticky.py --workdir=runs/default/dagger/last --bonus=0,0.5,1,2

The frames-only model does not know which way it was turning; the rules do (the action flown
last). A bonus keeps a turn going at flight time without the copycat effect of feeding that
action in during training. Writes sticky.json to the run's fly/ folder.
"""

import argparse
import json
import pathlib

import jax
import jax.numpy as jnp

from jaxnav.data.episodes import episode_ids
from jaxnav.models import streaming
from jaxnav.render import raycast
from jaxnav.render.camera import Camera
from jaxnav.rollout import flights, policies
from jaxnav.sim.env import Env
from jaxnav.training import checkpoint


def sticky_policy(model, params, seq_len: int, camera: Camera, bonus: float) -> policies.Policy:
  """`learned_policy` whose argmax adds `bonus` to the log-probability of the action flown last."""
  greedy = policies.learned_policy(model, params, seq_len, camera)
  step = streaming.make_step(model, "stream")

  def act(memory, env, mj_model, state, obs=None):
    obs = camera.observe(mj_model, state) if obs is None else obs
    frame = model.depth01(raycast.depth_to_mm(obs.depth_m))
    stream, logits = step(params, memory.stream, frame[None, :, :, None], obs.victim[None],
                          memory.flown[None], env.odometry(state)[None])
    logp = jax.nn.log_softmax(logits[0])
    last = jax.nn.one_hot(jnp.maximum(memory.flown, 0), logp.shape[0]) * (memory.flown >= 0)
    action = jnp.argmax(logp + bonus * last).astype(jnp.int32)
    return policies.Memory(stream=stream, flown=action), action

  return policies.Policy(init=greedy.init, act=act, camera=camera)


def main():
  p = argparse.ArgumentParser()
  p.add_argument("--workdir", required=True)
  p.add_argument("--bonus", default="0,0.5,1,2")
  a = p.parse_args()
  model, params, cfg, _ = checkpoint.load_model(a.workdir, "best")
  ids = episode_ids(cfg, "tune", None)
  env = Env(cfg)
  camera = Camera(env)
  rows = []
  for bonus in (float(b) for b in a.bonus.split(",")):
    pilot = sticky_policy(model, params, cfg.train.seq_len, camera, bonus)
    flown = flights.fly(env, ids, [0.0], min(cfg.data.worlds_per_batch, ids.size), True,
                        policy=pilot, desc=f"bonus {bonus}")[0]
    rows.append(dict(flights.summary(flown, cfg.sim.control_dt_s, pilot="model"), bonus=bonus))
    print(json.dumps({k: rows[-1][k] for k in ("bonus", "reached_first", "success",
                                               "scenery_collision", "timeout")}), flush=True)
  out = pathlib.Path(a.workdir) / "fly" / "sticky.json"
  out.parent.mkdir(parents=True, exist_ok=True)
  out.write_text(json.dumps(rows, indent=1))
  print(f"wrote {out}")


if __name__ == "__main__":
  main()
