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
from jaxnav.render.camera import Camera
from jaxnav.rollout import flights, policies
from jaxnav.sim.env import Env
from jaxnav.training import checkpoint


def sticky(bonus: float):
  """A `choose` for `learned_policy`: the argmax after adding `bonus` to the log-probability of
  the action flown last."""

  def choose(logits, flown):
    last = jax.nn.one_hot(jnp.maximum(flown, 0), logits.shape[0]) * (flown >= 0)
    return jnp.argmax(jax.nn.log_softmax(logits) + bonus * last)

  return choose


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
    pilot = policies.learned_policy(model, params, cfg.train.seq_len, camera, sticky(bonus))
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
