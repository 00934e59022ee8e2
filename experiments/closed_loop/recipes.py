"""DAgger recipes for the CPU default, several runs at once on one GPU, each round flown over
the 200 "tune" scenes (never the "unseen" ones): which recipe to make the README's.

  python experiments/closed_loop/recipes.py --out=runs/recipes [--seeds=0,1] [--only=a,b]

Every run is `python -m jaxnav.dagger --config=configs/default.py` with the recipe's overrides
and a training seed; runs that share a data config share its dataset (generated first). Writes
recipes.json (every round's row of every run) and recipes.md (the best round of each run by
its tune flights, mean over seeds) to --out, whatever finished within --timeout.
"""

import argparse
import collections
import json
import os
import pathlib
import subprocess
import sys
import time

BASE = ["--config=configs/default.py", "--config.dagger.fly_split=tune"]
FRESH = ["--config.dagger.scenes=fresh", "--config.dagger.rounds=4"]
# the CPU budget: fewer recorded scenes, a shorter round 0, rounds of a flat cost
LEAN = ["--config.data.num_episodes=120", "--config.data.worlds_per_batch=60",
        "--config.train.epochs=4", "--config.dagger.scenes=fresh", "--config.dagger.rounds=4",
        "--config.dagger.episodes=60", "--config.dagger.epochs=1",
        "--config.dagger.steps_per_epoch=600"]
OVER_RULES = ["--config.dagger.rules_prior=4"]   # each round also flies the model over the rules
WIDE = ["--config.camera.fovy_deg=90", "--config.camera.candidates=(28,40,32,28)"]
ACT = ["--config.model.prev_action_embed_dim=16"]
RECIPES = {
    "readme": [],                                              # one round over the train scenes
    "fresh4": FRESH,                                           # four rounds of fresh scenes
    "lean": LEAN,
    "lean_soft": LEAN + ["--config.train.score_temperature=0.3"],
    "lean_beta": LEAN + ["--config.dagger.expert_prob=0.5", "--config.dagger.expert_decay=0.5"],
    # what a real drone could have: a 90 degree camera (its candidate lists grown to keep every
    # in-view geom), the action flown last as an input (DAgger's labels on the states it leads
    # to are what keep it from copying), or both
    "fresh4_rules": FRESH + OVER_RULES,
    "fresh4_record_rules": FRESH + OVER_RULES + ["--config.dagger.record_over_rules=True"],
    "wide4": FRESH + WIDE,
    "act4": FRESH + ACT,
    "wide_act4": FRESH + WIDE + ACT,
    "lean_wide_act": LEAN + WIDE + ACT,
}
DATA_FLAGS = ("--config.camera.", "--config.data.")   # the overrides that change the dataset


def main():
  p = argparse.ArgumentParser()
  p.add_argument("--out", required=True)
  p.add_argument("--seeds", default="0,1")
  p.add_argument("--only", default=None)
  p.add_argument("--root", default="/tmp/recipes")
  p.add_argument("--timeout", type=float, default=540.0)
  a = p.parse_args()
  out, root = pathlib.Path(a.out), pathlib.Path(a.root)
  out.mkdir(parents=True, exist_ok=True)
  root.mkdir(parents=True, exist_ok=True)
  names = a.only.split(",") if a.only else list(RECIPES)
  seeds = [int(s) for s in a.seeds.split(",")]
  t0 = time.time()
  datasets = collections.OrderedDict()     # data overrides -> the run that generates them
  for name in names:
    key = tuple(f for f in RECIPES[name] if f.startswith(DATA_FLAGS))
    datasets.setdefault(key, root / f"data_{len(datasets)}")
  gens = [subprocess.Popen([sys.executable, "-m", "jaxnav.generate", *BASE, *key,
                            f"--workdir={wd}"], stdout=subprocess.DEVNULL,
                           stderr=open(root / f"generate_{i}.log", "w"))
          for i, (key, wd) in enumerate(datasets.items())]
  for g in gens:
    g.wait()
  print(f"datasets in {time.time() - t0:.0f} s", flush=True)
  runs = {}
  frac = f"{0.9 / (len(names) * len(seeds)):.3f}"
  for name in names:
    key = tuple(f for f in RECIPES[name] if f.startswith(DATA_FLAGS))
    for s in seeds:
      wd = root / f"{name}_s{s}"
      wd.mkdir(exist_ok=True)
      if not (wd / "dataset").exists():
        (wd / "dataset").symlink_to(datasets[key] / "dataset", target_is_directory=True)
      env = dict(os.environ, XLA_PYTHON_CLIENT_MEM_FRACTION=frac, TQDM_DISABLE="1")
      runs[(name, s)] = (wd, subprocess.Popen(
          [sys.executable, "-m", "jaxnav.dagger", *BASE, *RECIPES[name],
           f"--config.train.seed={s}", f"--workdir={wd}"], env=env,
          stdout=open(root / f"{name}_s{s}.log", "w"), stderr=subprocess.STDOUT))
  deadline = t0 + a.timeout
  for (name, s), (wd, proc) in runs.items():
    try:
      proc.wait(timeout=max(1.0, deadline - time.time()))
    except subprocess.TimeoutExpired:
      proc.kill()
  with open(out / "logs.txt", "w") as f:      # the end of every run's log, in one file
    for log in sorted(root.glob("*.log")):
      f.write(f"==== {log.name}\n" + "\n".join(log.read_text().splitlines()[-25:]) + "\n")
  table = {}
  for (name, s), (wd, _) in runs.items():
    rows = []
    for r in range(0, 9):
      run = wd if r == 0 else wd / "dagger" / f"round-{r:02d}"
      f = run / "fly" / "tune.json"
      if f.is_file():
        report = json.loads(f.read_text())
        by = {x["pilot"]: x for x in report["rows"]}
        rows.append(dict(round=r, **{f"{k}_{m}": by[k][m] for k in by
                                     for m in ("reached_first", "scenery_collision", "timeout")},
                         steps_per_s=report.get("model_steps_per_s")))
    table[f"{name}_s{s}"] = rows
  (out / "recipes.json").write_text(json.dumps(table, indent=1))
  lines = ["| recipe | seed | best round | reached first (tune) | scenery collision | per round |",
           "|---|---|---|---|---|---|"]
  for run, rows in table.items():
    if rows:
      best = max(rows, key=lambda r: r["model_reached_first"])
      lines.append(f"| {run.rsplit('_s', 1)[0]} | {run.rsplit('_s', 1)[1]} | {best['round']} | "
                   f"{best['model_reached_first']:.3f} | {best['model_scenery_collision']:.3f} | "
                   + " ".join(f"{r['model_reached_first']:.3f}" for r in rows)
                   + ("; over the rules " + " ".join(f"{r['model+rules_reached_first']:.3f}"
                                                     for r in rows)
                      if "model+rules_reached_first" in rows[0] else "") + " |")
  any_rows = next((rows for rows in table.values() if rows), None)
  if any_rows:
    lines.append(f"\nrules {any_rows[0]['rules_reached_first']:.3f}, expert "
                 f"{any_rows[0]['expert_reached_first']:.3f} (reached first, tune)")
  (out / "recipes.md").write_text("\n".join(lines) + "\n")
  print("\n".join(lines))
  print(f"total {time.time() - t0:.0f} s")


if __name__ == "__main__":
  main()
