"""Flight-time priors on a trained run: flies it over the 200 tune scenes with a bonus added to
its log-probabilities, one row per weight (0: the greedy policy of
`jaxnav.rollout.policies.learned_policy`).

  python experiments/closed_loop/priors.py --workdir=runs/default/dagger/last --prior=rules --weight=0,1,2,4
  python experiments/closed_loop/priors.py --workdir=runs/default/dagger/last --prior=sticky --weight=0,0.5,1,2

- `sticky`: the bonus goes to the action flown last. The frames-only model does not know which
  way it was turning; the rules do. A bonus keeps a turn going without the copycat effect of
  feeding that action in during training.
- `rules`: the bonus goes to the rule-based pilot's action on the same frame
  (`policies.rules_prior`): the model flies the rules' choice unless it prefers another by
  more than the weight, in nats; a large weight flies the rules alone.

Writes priors_<prior>.json to the run's fly/ folder.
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


def sticky_prior(bonus: float):
  """A `prior` for `learned_policy`: `bonus` on the action flown last."""

  def prior(env, state, obs, flown):
    return bonus * jax.nn.one_hot(jnp.maximum(flown, 0), len(env.actions)) * (flown >= 0)

  return prior


PRIORS = {"sticky": sticky_prior, "rules": policies.rules_prior}


def main():
  p = argparse.ArgumentParser()
  p.add_argument("--workdir", required=True)
  p.add_argument("--prior", choices=sorted(PRIORS), required=True)
  p.add_argument("--weight", default="0,1,2")
  p.add_argument("--split", default="tune")
  a = p.parse_args()
  model, params, cfg, _ = checkpoint.load_model(a.workdir, "best")
  ids = episode_ids(cfg, a.split, None)
  env = Env(cfg)
  camera = Camera(env)
  rows = []
  for weight in (float(w) for w in a.weight.split(",")):
    pilot = policies.learned_policy(model, params, cfg.train.seq_len, camera,
                                    PRIORS[a.prior](weight))
    flown = flights.fly(env, ids, [0.0], min(cfg.data.worlds_per_batch, ids.size), True,
                        policy=pilot, desc=f"{a.prior} {weight}")[0]
    rows.append(dict(flights.summary(flown, cfg.sim.control_dt_s, pilot="model"),
                     prior=a.prior, weight=weight, split=a.split))
    print(json.dumps({k: rows[-1][k] for k in ("prior", "weight", "reached_first", "success",
                                               "scenery_collision", "timeout")}), flush=True)
  out = pathlib.Path(a.workdir) / "fly" / f"priors_{a.prior}_{a.split}.json"
  out.parent.mkdir(parents=True, exist_ok=True)
  out.write_text(json.dumps(rows, indent=1))
  print(f"wrote {out}")


if __name__ == "__main__":
  main()
