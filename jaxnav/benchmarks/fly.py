"""Closed-loop rates over training seeds: the learned pilot, the rule-based pilot and the expert.

  python -m jaxnav.benchmark fly --workdir=runs/default/dagger/last,runs/seed1/dagger/last --split=unseen
  python -m jaxnav.benchmark fly --workdir=runs/gpu/dagger/best --split=unseen --episodes=1000
  python -m jaxnav.benchmark fly --workdir=A,B,C --split=tune --episodes=1000 --worlds=1000   # GPU

Each --workdir is one trained run (one training seed) of the same data config; every run's
model flies the same episodes of --split ("unseen": scenes no run trained, validated or
tuned on), and the rules and the expert fly them once beside it. With a rules prior (each
run's `dagger.rules_prior`, or --rules_prior) each model also flies over the rule-based pilot
(`policies.rules_prior`), the row "model+rules". The table gives each rate of the model (and
of the model over the rules) as the mean and standard error over the runs (with every run's
value), and the rules' and the expert's: reached a victim before any collision, success (a
victim and no collision), scenery and bird collisions, timeouts, the time to the first
victim, and the model's flown steps per second (compile excluded). A second table sets the
model's rate of reaching a victim first (alone and over the rules) against the rules' scene
by scene: the difference in points with its standard error over the scenes and over the
runs, and the scenes each reached first where the other did not; a third counts each
pilot's scenery collisions by the action flown into them. Writes
fly_<split>.{json,md,png} to --out; a report there of other runs or options is refused
before any flight (--overwrite replaces it), the same comparison flown again replaces its own.
"""

from __future__ import annotations

import json
import pathlib
import textwrap

import numpy as np
from absl import flags

from jaxnav.data import episodes as episodes_
from jaxnav.errors import ConfigError, DataError
from jaxnav.figures import plt, save_figure
from jaxnav.files import atomic_write, read_json_text
from jaxnav.reporting import device_name, markdown_table, print_table, write_results
from jaxnav.rollout import closed_loop, flights
from jaxnav.training import checkpoint

_WORKDIRS = flags.DEFINE_list("workdir", None, "Trained runs, one per training seed.",
                              required=True)
_SPLIT = flags.DEFINE_enum("split", "unseen", list(episodes_.SPLITS), "Whose episodes to fly.")
_EPISODES = flags.DEFINE_integer("episodes", None, "The split's first N episodes ('unseen': N "
                                 "new scenes, 200 by default).", lower_bound=1)
_WHICH = flags.DEFINE_enum("which", "best", ["best", "latest"], "Checkpoint of each run.")
_OUT = flags.DEFINE_string("out", "runs/benchmarks", "Output folder.")
_RULES_PRIOR = flags.DEFINE_float("rules_prior", None, "Also fly each model over the rule-based "
                                  "pilot with this many nats on the rules' action (0: not "
                                  "flown; default: each run's dagger.rules_prior).",
                                  lower_bound=0.0)
_VETO = flags.DEFINE_boolean("veto", None, "Fly each model (alone and over the rules) with the "
                             "rules' veto on its clearance: no level move toward scenery nearer "
                             "than expert.backoff_m in its ring's or memory's clearance (default: "
                             "the run's dagger.veto).")
_WORLDS = flags.DEFINE_integer("worlds", None, "Episodes flown at once (default: each run's "
                               "data.worlds_per_batch); e.g. 1000 to fly a CPU run's scenes on a "
                               "GPU in one batch. The flights do not depend on it (checked on the "
                               "CPU).", lower_bound=1)
_OVERWRITE = flags.DEFINE_boolean("overwrite", False, "Replace --out's fly_<split> report even "
                                  "when it holds the flights of other runs or options.")

LEARNED = ("model", "model+rules")   # rows flown by each run's model (`closed_loop.fly`)
COLOURS = {"model": "tab:blue", "model+rules": "tab:cyan", "rules": "tab:orange",
           "expert": "tab:green"}
RATES = ("reached_first", "success", "scenery_collision", "bird_collision", "timeout")


def mean_se(values) -> tuple[float, float]:
  """Mean and standard error (sample std / sqrt(n); 0 for one value)."""
  v = np.asarray(values, np.float64)
  se = float(v.std(ddof=1) / np.sqrt(v.size)) if v.size > 1 else 0.0
  return float(v.mean()), se


def aggregate(reports: list[dict]) -> list[dict]:
  """One row per pilot: the model's rates (and the model's over the rules, where flown) as
  mean and standard error over the runs (and each run's), the rules' and the expert's as
  flown once."""
  rows = []
  for pilot in LEARNED:
    each = [next((r for r in rep["rows"] if r["pilot"] == pilot), None) for rep in reports]
    if any(r is None for r in each):
      continue
    row = dict(pilot=pilot, runs=len(each), episodes=each[0]["episodes"])
    for k in RATES:
      m, se = mean_se([r[k] for r in each])
      row[k] = round(m, 4)
      row[f"{k}_se"] = round(se, 4)
    row["reached_first_each"] = [r["reached_first"] for r in each]
    times = [r["first_victim_s"] for r in each if r["first_victim_s"] is not None]
    row["first_victim_s"] = round(float(np.mean(times)), 1) if times else None
    if pilot == "model":
      row["steps_per_s"] = round(float(np.mean([rep["model_steps_per_s"] for rep in reports])))
    rows.append(row)
  for pilot in ("rules", "expert"):
    r = next(x for x in reports[0]["rows"] if x["pilot"] == pilot)
    rows.append(dict(pilot=pilot, runs=1, episodes=r["episodes"],
                     **{k: r[k] for k in RATES}, first_victim_s=r["first_victim_s"]))
  return rows


def against_rules(each: dict[str, np.ndarray], rules: np.ndarray) -> list[dict]:
  """Each learned pilot's rate of reaching a victim first less the rules', paired scene by
  scene. each: pilot -> (runs, E) bool its outcome in each of E episodes, run by run; rules:
  (E,) bool the rules' in the same episodes. One row per pilot: the difference in points
  (the mean over runs and scenes); its standard error over the scenes (each scene's
  difference averaged over the runs first: how far another draw of scenes could move it)
  and over the runs (how far another draw of training seeds could); and the episodes it
  reached first where the rules did not (`better`) and the reverse (`worse`), summed over
  the runs."""
  theirs = np.asarray(rules, np.float64)
  rows = []
  for pilot, ours in each.items():
    diff = np.asarray(ours, np.float64) - theirs                 # (runs, E) in {-1, 0, 1}
    _, over_scenes = mean_se(diff.mean(0))
    _, over_runs = mean_se(diff.mean(1))
    rows.append(dict(pilot=pilot, against="rules", runs=diff.shape[0], episodes=diff.shape[1],
                     points=round(100 * float(diff.mean()), 2),
                     se_scenes=round(100 * over_scenes, 2), se_runs=round(100 * over_runs, 2),
                     better=int((diff > 0).sum()), worse=int((diff < 0).sum())))
  return rows


def crash_actions(reports: list[dict]) -> list[dict]:
  """One row per pilot: its scenery collisions by the action flown into them, summed over
  the runs for the model (and the model over the rules), as flown once for the rules and
  the expert."""
  rows = []
  for pilot in LEARNED:
    each = [rep["crash_actions"].get(pilot) for rep in reports]
    if all(each):
      rows.append(dict(pilot=pilot, runs=len(each), **{a: sum(c[a] for c in each) for a in each[0]}))
  return rows + [dict(pilot=p, runs=1, **reports[0]["crash_actions"][p]) for p in ("rules", "expert")]


def plot(path: pathlib.Path, rows: list[dict], title: str) -> pathlib.Path:
  fig, ax = plt.subplots(figsize=(8, 3.8))
  x = np.arange(len(RATES))
  width = 0.8 / len(rows)
  for i, row in enumerate(rows):
    colour = COLOURS[row["pilot"]]
    err = [row.get(f"{k}_se", 0.0) for k in RATES]
    label = f"{row['pilot']} ({row['runs']} run{'s' if row['runs'] > 1 else ''})"
    ax.bar(x + (i - (len(rows) - 1) / 2) * width, [row[k] for k in RATES], width, yerr=err,
           capsize=3, color=colour, label=label)
  ax.set_xticks(x, [k.replace("_", " ") for k in RATES])
  ax.set_ylabel("fraction of episodes")
  ax.set_ylim(0, 1)
  ax.set_title("\n".join(textwrap.wrap(title, 110)), fontsize=9)   # long workdirs: wrapped
  ax.legend(fontsize=8)
  fig.tight_layout()
  return save_figure(fig, path, dpi=110, tight=False)


def check_report(out: pathlib.Path, split: str, comparison: dict, overwrite: bool,
                 typed: str) -> None:
  """ConfigError when out/fly_<split>.json holds another comparison than `comparison` (its
  runs, resolved, and options; a report without one, or one that does not parse, counts as
  another): what a user flew is not replaced unless `overwrite`. typed: --workdir as given."""
  path = out / f"fly_{split}.json"
  if overwrite or not path.exists():
    return
  try:
    theirs = json.loads(read_json_text(path))
  except DataError:
    theirs = None
  if not isinstance(theirs, dict) or theirs.get("comparison") != comparison:
    held = theirs.get("comparison") if isinstance(theirs, dict) else None
    held = (f"runs {','.join(held['workdirs'])}" if isinstance(held, dict) and "workdirs" in held
            else "runs not recorded")
    raise ConfigError(f"'{path}' holds the flights of another comparison ({held}, or other "
                      f"options) than --workdir={typed} (runs {','.join(comparison['workdirs'])}):"
                      " pass --out=DIR for this one, or --overwrite to replace it")


def run():
  workdirs = [pathlib.Path(w) for w in _WORKDIRS.value]
  split = _SPLIT.value
  out = pathlib.Path(_OUT.value)
  comparison = dict(workdirs=[str(w.resolve()) for w in workdirs], which=_WHICH.value,
                    episodes=_EPISODES.value, rules_prior=_RULES_PRIOR.value, veto=_VETO.value)
  check_report(out, split, comparison, _OVERWRITE.value, ','.join(_WORKDIRS.value))
  worlds = set()
  for wd in workdirs:             # the same scenes for every run, before any flight
    cfg, _ = checkpoint.read_run_files(wd)
    worlds.add(json.dumps({k: v for k, v in flights.cache_key(cfg, [], None).items()
                           if k != "ids"}, sort_keys=True, default=list))
  if len(worlds) > 1:
    raise ConfigError(f"the runs {', '.join(map(str, workdirs))} fly different worlds (scene, "
                      "drone, camera, expert, episode length or seed): not comparable")
  reports, theirs = [], None
  for wd in workdirs:
    report = closed_loop.fly(wd, split, _WHICH.value, _EPISODES.value, reference_flights=theirs,
                             rules_prior=_RULES_PRIOR.value, veto=_VETO.value,
                             worlds=_WORLDS.value)
    theirs = {k: report["flights"][k] for k in ("rules", "expert")}
    reports.append(report)
  rows = aggregate(reports)
  title = (f"{rows[0]['episodes']} '{split}' episodes, {len(workdirs)} run(s): "
           f"{', '.join(map(str, workdirs))}")
  print(f"device: {device_name()}; {title}")
  print_table([{k: v for k, v in r.items() if k != "reached_first_each"} for r in rows])
  first = lambda f: flights.outcomes(f)["reached_first"]
  each = {p: np.stack([first(rep["flights"][p]) for rep in reports])    # (runs, episodes)
          for p in LEARNED if all(p in rep["flights"] for rep in reports)}
  rules_first = first(reports[0]["flights"]["rules"])
  paired = against_rules(each, rules_first)
  print("reached a victim first, less the rules' in the same scenes (points; standard error "
        "over the scenes and over the runs):")
  print_table(paired)
  crashes = crash_actions(reports)
  print("scenery collisions by the action flown into them (summed over the runs):")
  print_table(crashes)
  extra = dict(split=split, workdirs=[str(w) for w in workdirs], which=_WHICH.value,
               comparison=comparison,
               episode_ids=reports[0]["episode_ids"], against_rules=paired,
               crash_actions=crashes,
               rules_reached_first=rules_first.astype(int).tolist(),
               per_run=[{"workdir": str(w), "rows": r["rows"], "steps_per_s": r["model_steps_per_s"],
                         "reached_first": {p: v[i].astype(int).tolist() for p, v in each.items()}}
                        for i, (w, r) in enumerate(zip(workdirs, reports))])
  path = write_results(out, f"fly_{split}", rows, extra)
  keys = list(dict.fromkeys(k for r in rows for k in r))
  atomic_write(out / f"fly_{split}.md", ("\n".join(
      [f"# Closed loop: {title}", "", *markdown_table(rows, keys), "",
       "## Scenery collisions by the action flown into them (summed over the runs)", "",
       *markdown_table(crashes, list(crashes[0]))]) + "\n").encode())
  png = plot(out / f"fly_{split}.png", rows, title)
  print(f"results: {path}, {out / f'fly_{split}.md'} and {png}")
  return json.loads(path.read_text())
