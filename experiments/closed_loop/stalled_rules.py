"""Does the model fly better alone until it stalls, and over the rules only then?

  python experiments/closed_loop/stalled_rules.py --workdir=RUN[,RUN...] [--split=tune]
      [--gates=30:1,20:0.5,50:1.5,30:2,30:3] [--episodes=N] [--out=runs/stalled_rules]

Alone the README model is struck by fewer birds and flies into less scenery than over the
rules, but times out twice as often; over the rules it times out as often as the rules.
Each run's model (checkpoint 'best', with the rules' veto, as the run's own flights fly it)
is flown over the split's scenes over the rules at the run's `dagger.rules_prior` on every
step, and then for each gate K:D of --gates over the rules only where it closed in on its
victim by less than D m over the last K control steps (`policies.when_stalled`), alone on
the others. Prints one row per run and gate, and writes stalled_rules.json and
stalled_rules.png (reached a victim first, per gate, each run and their mean) under --out.
"""

import argparse
import pathlib

import numpy as np

from jaxnav.data.episodes import episode_ids
from jaxnav.figures import plt, save_figure
from jaxnav.render.camera import Camera
from jaxnav.reporting import device_name, print_table, write_results
from jaxnav.rollout import flights, policies
from jaxnav.sim.env import Env
from jaxnav.training import checkpoint

EVERY_STEP = "every step"


def fly_gates(workdir: str, split: str, episodes: int | None, gates: list[tuple[int, float]]):
  """{gate name: flights.summary row} of the run's model over the rules on every step and
  through each (steps, metres) stall gate."""
  model, params, cfg, _ = checkpoint.load_model(workdir, "best")
  ids = episode_ids(cfg, split, episodes)
  env = Env(cfg)
  camera = Camera(env)
  guard = policies.clearance_veto(cfg.expert.backoff_m) if cfg.dagger.veto else None
  rules = policies.rules_prior(cfg.dagger.rules_prior)
  priors = {EVERY_STEP: rules} | {f"{k}:{d:g}": policies.when_stalled(rules, k, d)
                                  for k, d in gates}
  rows = {}
  for name, prior in priors.items():
    flown = flights.fly(env, ids, [0.0], min(cfg.data.worlds_per_batch, ids.size), True,
                        policy=policies.learned_policy(model, params, cfg.train.seq_len, camera,
                                                       policies.summed(prior, guard)),
                        desc=f"{name} of {workdir}")[0]
    rows[name] = flights.summary(flown, cfg.sim.control_dt_s, pilot=name)
  return rows


def main():
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--workdir", required=True, help="runs, comma-separated")
  p.add_argument("--split", default="tune")
  p.add_argument("--episodes", type=int, default=None)
  p.add_argument("--gates", default="30:1,20:0.5,50:1.5,30:2,30:3",
                 help="K:D, comma-separated: over the rules where the drone closed in by less "
                      "than D m in K control steps")
  p.add_argument("--out", default="runs/stalled_rules")
  args = p.parse_args()
  gates = [(int(k), float(d)) for k, d in (g.split(":") for g in args.gates.split(","))]
  runs = args.workdir.split(",")
  by_run = {run: fly_gates(run, args.split, args.episodes, gates) for run in runs}
  keys = ("reached_first", "timeout", "bird_collision", "scenery_collision")
  rows = [dict(run=run, gate=name, **{k: round(float(r[k]), 3) for k in keys})
          for run, flown in by_run.items() for name, r in flown.items()]
  names = list(next(iter(by_run.values())))
  means = {n: float(np.mean([by_run[run][n]["reached_first"] for run in runs])) for n in names}
  print(f"device: {device_name()}; the '{args.split}' scenes; reached a victim first over the "
        "rules on every step, and only where stalled (K:D, D m in K steps):")
  print_table(rows)
  out = pathlib.Path(args.out)
  written = write_results(out, "stalled_rules", rows, dict(split=args.split, gates=args.gates,
                                                           runs=runs, mean_reached_first=means))
  fig, ax = plt.subplots(figsize=(6, 3.5))
  x = np.arange(len(names))
  for i, run in enumerate(runs):
    ax.scatter(x, [by_run[run][n]["reached_first"] for n in names], s=14, alpha=0.6,
               label=pathlib.Path(run).parts[-3] if len(pathlib.Path(run).parts) > 2 else run)
  ax.bar(x, [means[n] for n in names], color="none", edgecolor="k", label="mean")
  ax.set_xticks(x, names, rotation=20)
  ax.set(ylabel="reached a victim first", ylim=(0.5, 0.9),
         title=f"over the rules, on every step or where stalled ({args.split})")
  ax.legend(fontsize=7)
  png = save_figure(fig, out / "stalled_rules.png", dpi=100)
  print(f"wrote {written} and {png}")


if __name__ == "__main__":
  main()
