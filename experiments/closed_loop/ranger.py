"""Do the rules stop backing and strafing into the scenery when they see beside and behind them?

  python experiments/closed_loop/ranger.py [--pixels=8,16] [--episodes=200] [--split=tune]
                                           [--config=configs/default.py] [--out=runs/ranger]

The rule-based pilot (`jaxnav.expert.rules`) flies the split's scenes from one config with
the forward depth camera alone (`camera.ring_pixels = 0`), and again with a ring of range
cameras (`camera.ring_pixels = N` for each N of --pixels: four N x N views of 90 degrees,
`render/ring.py`), whose clearance keeps it from stepping back or detouring sideways into
nearer scenery. No training: it asks whether the information is worth giving a model.

Prints one row per pilot (reached a victim first, scenery collisions, the actions flown into
them) and the paired difference each ring makes over the same scenes; writes ranger.json and
ranger.png under --out.
"""

import argparse
import json
import pathlib

import numpy as np

from jaxnav import config as jconfig
from jaxnav.data.episodes import episode_ids
from jaxnav.reporting import device_name, print_table
from jaxnav.render.camera import Camera
from jaxnav.rollout import flights, policies
from jaxnav.sim.env import Env


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--config", default="configs/default.py")
  parser.add_argument("--split", default="tune")
  parser.add_argument("--episodes", type=int, default=200)
  parser.add_argument("--pixels", default="8,16", help="ring views of N x N pixels, comma-separated")
  parser.add_argument("--out", default="runs/ranger")
  args = parser.parse_args()
  cfg = jconfig.load_config_file(args.config)
  cfg.camera.ring_pixels = 0        # the rules' baseline: the forward camera alone
  ids = episode_ids(cfg, args.split, args.episodes)
  worlds = min(cfg.data.worlds_per_batch, ids.size)
  env = Env(cfg)
  flown = {"rules": flights.fly(env, ids, [0.0], worlds, desc="rules",
                                policy=policies.rules_policy(Camera(env)))[0]}
  for n in (int(p) for p in args.pixels.split(",")):
    ringed = cfg.copy_and_resolve_references()
    ringed.camera.ring_pixels = n
    env_n = Env(ringed)
    flown[f"rules+ring{n}"] = flights.fly(env_n, ids, [0.0], worlds, desc=f"rules with a ring of {n} px",
                                          policy=policies.rules_policy(Camera(env_n)))[0]
  flown["expert"] = flights.fly(env, ids, [0.0], worlds, desc="expert")[0]
  dt = cfg.sim.control_dt_s
  rows = [flights.summary(f, dt, pilot=k) for k, f in flown.items()]
  crashes = {k: flights.crash_actions(f, env.action_names) for k, f in flown.items()}
  print(f"device: {device_name()}; {ids.size} '{args.split}' episodes, {args.config}; ring views "
        f"of 90 degrees to {cfg.camera.ring_range_m:g} m")
  print_table(rows)
  print("scenery collisions by the action flown into them:")
  print_table([dict(pilot=k, **v) for k, v in crashes.items()])
  first = {k: flights.outcomes(f)["reached_first"] for k, f in flown.items()}
  paired = {}
  for k in first:
    if k.startswith("rules+"):
      diff = first[k].astype(float) - first["rules"]
      paired[k] = dict(gained=int(np.sum(first[k] & ~first["rules"])),
                       lost=int(np.sum(first["rules"] & ~first[k])),
                       difference=float(diff.mean()),
                       standard_error=float(diff.std(ddof=1) / np.sqrt(diff.size)))
      print(f"{k} against the rules over the same scenes: {paired[k]['gained']} reached first only "
            f"with the ring, {paired[k]['lost']} only without; {100 * paired[k]['difference']:+.1f} "
            f"+- {100 * paired[k]['standard_error']:.1f} points (paired standard error)")
  out = pathlib.Path(args.out)
  out.mkdir(parents=True, exist_ok=True)
  last = [k for k in flown if k.startswith("rules+")][-1]
  flights.plot(out / "ranger.png", rows, [r["pilot"] for r in rows], flown[last],
               f"the rules with and without a ring of range cameras, {args.split} split",
               under=flown["expert"], caption=f" flown by {last} (dotted grey: the expert's)")
  (out / "ranger.json").write_text(json.dumps(dict(
      config=args.config, split=args.split, episode_ids=ids.tolist(),
      ring_range_m=cfg.camera.ring_range_m, rows=rows, crash_actions=crashes, paired=paired,
      failures={k: flights.failures(f, ids) for k, f in flown.items()}), indent=1, default=float))
  print(f"wrote {out / 'ranger.json'} and {out / 'ranger.png'}")


if __name__ == "__main__":
  main()
