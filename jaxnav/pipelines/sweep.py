"""Sweeps: a grid of config overrides, one training run per point, one results table.

A sweep file defines `get_sweep()` returning either a list of runs, each a dict
{dotted.key: value}, or a grid {dotted.key: [values]} (every combination). Runs whose
data sections are identical share one dataset in DIR/datasets/<hash>. After training, each
run's model flies the episodes of a split in closed loop (`jaxnav.fly`), beside the
expert: the windowed scores alone ranked models backwards (experiments/results.md, "Closed
loop", first flights).
"""

from __future__ import annotations

import csv
import hashlib
import importlib.util
import io
import itertools
import json
import math
import pathlib
import re

import ml_collections

from jaxnav import schema
from jaxnav.errors import ConfigError
from jaxnav.data import dataset
from jaxnav.data.generate import data_config_json, generate
from jaxnav.errors import TrainingDiverged
from jaxnav.files import atomic_write, workdir_lock, write_json
from jaxnav.reporting import markdown_table
from jaxnav.rollout import closed_loop
from jaxnav.pipelines.config import SECTIONS, validate
from jaxnav.training import history, loop, parallel

COLUMNS = ("run", "overrides", "status", "epochs", "final/train_accuracy", "final/val_accuracy",
           "final/val_macro_f1", "final/val_own_macro_f1", "best/val_accuracy", "best/val_macro_f1",
           "best/epoch", "fly/reached_first", "fly/success", "fly/rules_reached_first",
           "fly/expert_reached_first")


def load_sweep(path) -> list[dict]:
  """The runs of a sweep file: a list of {dotted.key: value} dicts."""
  path = pathlib.Path(path)
  if not path.is_file():
    raise ConfigError(f"sweep file '{path}' does not exist")
  spec = importlib.util.spec_from_file_location(f"_jaxnav_sweep_{path.stem}", path)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  if not hasattr(module, "get_sweep"):
    raise ConfigError(f"sweep file '{path}' has no get_sweep() function")
  return expand(module.get_sweep())


def expand(spec) -> list[dict]:
  """A list of override dicts as is; a grid {key: [values]} as the product of its values."""
  if isinstance(spec, dict):
    keys = list(spec)
    for k in keys:
      if not isinstance(spec[k], (list, tuple)):
        raise ConfigError(f"sweep grid entry '{k}' must be a list of values")
    return [dict(zip(keys, values)) for values in itertools.product(*(spec[k] for k in keys))]
  if isinstance(spec, (list, tuple)) and all(isinstance(r, dict) for r in spec) and spec:
    return [dict(r) for r in spec]
  raise ConfigError("get_sweep() must return a non-empty list of {dotted.key: value} "
                            "dicts or a grid {dotted.key: [values]}")


def apply_overrides(cfg: ml_collections.ConfigDict, overrides: dict) -> ml_collections.ConfigDict:
  """A copy of cfg with each {dotted.field: value} of a sweep run set (the names
  `--config.x.y=v` uses); an unknown field or a wrong type is a ConfigError naming it."""
  return schema.override(cfg, overrides, SECTIONS, what="sweep override")


def _check_resume(workdir: pathlib.Path, record: dict, base_cfg) -> None:
  """A sweep directory is resumed only by the same base config and runs (before any compute)."""
  path = workdir / "sweep.json"
  if not path.is_file():
    return
  old = json.loads(path.read_text())
  if "base_config" in old:
    diff = schema.differences(schema.load(json.dumps(old["base_config"])), base_cfg)
    if diff:
      raise ConfigError(
          f"'{workdir}' holds a sweep from a different base config ({', '.join(diff[:5])}"
          f"{' ...' if len(diff) > 5 else ''} changed); resume it with the same --config and "
          "overrides, or use a new --workdir")
  if old.get("runs") != record["runs"]:
    raise ConfigError(f"'{workdir}' holds a different sweep ({[r['name'] for r in old['runs']]}); "
                              "use a new --workdir")


def run_name(index: int, overrides: dict) -> str:
  parts = [f"{k.split('.')[-1]}={v}" for k, v in overrides.items()]
  name = re.sub(r"[^A-Za-z0-9_.=,+-]", "", ",".join(parts))[:80]
  return f"{index:02d}_{name}" if name else f"{index:02d}"


def dataset_key(cfg) -> str:
  return hashlib.sha256(data_config_json(cfg).encode()).hexdigest()[:12]


def summarize(history: list[dict]) -> dict:
  """Final and best (by val/macro_f1) metrics of a run's metrics.jsonl lines."""
  if not history:
    return {}
  final = history[-1]
  best = max(history, key=lambda m: m["val/macro_f1"] if math.isfinite(m["val/macro_f1"]) else -1)
  return {"epochs": final["epoch"], "final/train_accuracy": final["train/accuracy"],
          "final/val_accuracy": final["val/accuracy"], "final/val_macro_f1": final["val/macro_f1"],
          "final/val_own_macro_f1": final.get("val/own_macro_f1", ""),   # runs from before it
          "best/val_accuracy": max(m["val/accuracy"] for m in history),
          "best/val_macro_f1": best["val/macro_f1"], "best/epoch": best["epoch"]}


def write_tables(rows: list[dict], workdir: pathlib.Path, title: str) -> None:
  f = io.StringIO(newline="")
  w = csv.DictWriter(f, fieldnames=COLUMNS)
  w.writeheader()
  for r in rows:
    w.writerow({c: r.get(c, "") for c in COLUMNS})
  atomic_write(workdir / "results.csv", f.getvalue().encode())
  lines = [f"# {title}", "", "best/val_accuracy is the highest over epochs; best/* otherwise "
           "refers to the epoch with the highest val/macro_f1.", "",
           *markdown_table(rows, COLUMNS)]
  atomic_write(workdir / "results.md", ("\n".join(lines) + "\n").encode())


def run_sweep(base_cfg, runs: list[dict], workdir, title: str = "sweep",
              progress: bool = True, fly_split: str | None = "val") -> list[dict]:
  """Trains every run of the sweep in DIR/runs/<name> (resuming finished or killed ones),
  then flies its best checkpoint over the episodes of `fly_split` (None: no flights).

  Returns:
    One row per run (the columns of DIR/results.csv / results.md).
  """
  workdir = pathlib.Path(workdir)
  cfgs = [apply_overrides(base_cfg, o) for o in runs]
  for o, c in zip(runs, cfgs):   # every point checked before any compute
    try:
      validate(c)
      devices = parallel.num_devices(parallel.data_mesh(c.train.data_parallel))
      parallel.check_batch_sizes(c.train, devices)
    except ConfigError as e:
      raise ConfigError(f"sweep run {o}: {e}") from e
  record = dict(title=title, base_config=json.loads(schema.dump(base_cfg)),
                runs=[{"name": run_name(i, o), "overrides": o} for i, o in enumerate(runs)])
  record = json.loads(json.dumps(record, default=str))
  _check_resume(workdir, record, base_cfg)
  with workdir_lock(workdir):        # one command writes the sweep's folder at a time
    write_json(workdir / "sweep.json", record, sort_keys=False)
    rows, references = [], {}   # dataset key -> the rules' and the expert's flights (runs sharing data)
    for i, (overrides, cfg) in enumerate(zip(runs, cfgs)):
      name = run_name(i, overrides)
      if progress:
        print(f"=== sweep run {i + 1}/{len(runs)}: {name}")
      data_dir = workdir / "datasets" / dataset_key(cfg)
      if not (data_dir / dataset.MANIFEST).is_file():
        generate(cfg, data_dir, progress=progress)
      run_dir = workdir / "runs" / name
      dataset.link_dataset(run_dir, data_dir)
      row = {"run": name, "overrides": " ".join(f"{k}={v}" for k, v in overrides.items())}
      try:
        loop.train(cfg, run_dir, progress=progress)
        row["status"] = "done"
      except TrainingDiverged as e:
        row["status"] = f"diverged: {e}".split(";")[0]
      row.update(summarize(history.read_metrics(run_dir / history.METRICS_FILE)))
      if fly_split and row["status"] == "done":
        key = dataset_key(cfg)
        flown = closed_loop.fly(run_dir, fly_split, progress=progress,
                                reference_flights=references.get(key))
        references[key] = {k: flown["flights"][k] for k in ("rules", "expert")}
        by = {x["pilot"]: x for x in flown["rows"]}
        row.update({"fly/reached_first": by["model"]["reached_first"], "fly/success": by["model"]["success"],
                    "fly/rules_reached_first": by["rules"]["reached_first"],
                    "fly/expert_reached_first": by["expert"]["reached_first"]})
      rows.append(row)
      write_tables(rows, workdir, title)
    if progress:
      print((workdir / "results.md").read_text())
  return rows
