"""Every benchmark command runs at a small size on the CPU and writes its results (no timing is
asserted: the figures are recorded in experiments/, measured where they are reported)."""

import json
import os
import pathlib
import subprocess
import sys

import jax
import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
TINY = f"""import sys
sys.path.insert(0, {str(REPO / 'tests')!r})
from conftest import tiny_config


def get_config():
  return tiny_config()
"""


def bench(tmp_path, *args) -> dict:
  cfg = tmp_path / "tiny.py"
  cfg.write_text(TINY)
  env = dict(os.environ, PYTHONPATH=str(REPO), JAXNAV_TEST_CACHE=jax.config.jax_compilation_cache_dir)
  args = [a.replace("TINY", str(cfg)) for a in args]
  r = subprocess.run([sys.executable, "-m", "jaxnav.benchmark", *args, f"--out={tmp_path}"],
                     cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
  assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
  return r


@pytest.mark.slow
@pytest.mark.parametrize("name,args,out", [
    ("render", ["--config=TINY", "--batch=2,4", "--scenes=2", "--reference_frames=4", "--threads=1"], "render.json"),
    ("generate", ["--config=TINY", "--worlds=2", "--steps=2", "--nopaper_dataset"], "generate.json"),
    ("latency", ["--config=TINY", "--frames=3", "--warmup=1", "--batches=1,2", "--min_seconds=0"], "latency.json"),
    ("train", ["--config=TINY", "--batch=8", "--frames=40", "--steps=2", "--data=device", "--data=host",
               "--config.train.cost_weight=0.5", "--config.camera.ring_pixels=8",
               "--config.model.bird_headings=4"], "train.json"),
    ("expert", ["--config=TINY", "--episodes=2", "--worlds=2", "--noise=0"], "expert.json"),
    ("train", ["--config=TINY", "--batch=8", "--frames=40", "--steps=2", "--processes=1,2"], "train.json"),
])
def test_a_benchmark_runs_small_and_writes_its_results(tmp_path, name, args, out):
  bench(tmp_path, name, *args)
  result = json.loads((tmp_path / out).read_text())
  assert result["rows"] and result["device"].startswith("cpu")
  if name == "latency":
    assert all(r["median_ms"] > 0 for r in result["rows"] if "median_ms" in r)
  if "--processes=1,2" in args:          # one row per job size, timed on all its devices
    assert [(r["processes"], r["devices"]) for r in result["rows"]] == [(1, 1), (2, 2)]


@pytest.mark.slow
def test_an_unknown_benchmark_or_a_bad_list_is_one_line(tmp_path):
  r = subprocess.run([sys.executable, "-m", "jaxnav.benchmark", "renderer"], cwd=tmp_path,
                     env=dict(os.environ, PYTHONPATH=str(REPO)), capture_output=True, text=True)
  assert r.returncode != 0 and "usage: python -m jaxnav.benchmark" in r.stderr + r.stdout
  r = subprocess.run([sys.executable, "-m", "jaxnav.benchmark", "render", "--batch=16,many"],
                     cwd=tmp_path, env=dict(os.environ, PYTHONPATH=str(REPO)), capture_output=True,
                     text=True, timeout=300)
  assert r.returncode == 1 and "--batch=16,many: expected integers" in r.stderr
  assert "Traceback" not in r.stderr


def test_fly_rates_over_seeds_are_mean_and_standard_error():
  from jaxnav.benchmarks import fly
  assert fly.mean_se([0.7, 0.8]) == pytest.approx((0.75, 0.05))
  assert fly.mean_se([0.6]) == (0.6, 0.0)
  def report(rate, pilot_rates):
    rows = [dict(pilot=p, episodes=4, success=r, reached_first=r, scenery_collision=0.25,
                 bird_collision=0.0, timeout=0.0, first_victim_s=9.0)
            for p, r in [("model", rate)] + pilot_rates]
    return dict(rows=rows, model_steps_per_s=100.0)
  rows = fly.aggregate([report(0.5, [("rules", 0.75), ("expert", 1.0)]),
                        report(0.75, [("rules", 0.75), ("expert", 1.0)])])
  model, rules, expert = rows
  assert model["reached_first"] == 0.625 and model["reached_first_se"] == 0.125
  assert model["runs"] == 2 and model["reached_first_each"] == [0.5, 0.75]
  assert rules["reached_first"] == 0.75 and expert["reached_first"] == 1.0
  over = fly.aggregate([report(0.5, [("model+rules", 0.75), ("rules", 0.75), ("expert", 1.0)]),
                        report(0.75, [("model+rules", 1.0), ("rules", 0.75), ("expert", 1.0)])])
  assert [r["pilot"] for r in over] == ["model", "model+rules", "rules", "expert"]
  assert over[1]["reached_first"] == 0.875 and over[1]["reached_first_se"] == 0.125
  assert over[1]["reached_first_each"] == [0.75, 1.0]
  named = lambda *n: dict(crash_actions={p: dict(left=k, forward=1) for p, k in n})
  crashes = fly.crash_actions([named(("model", 2), ("rules", 3), ("expert", 0)),
                               named(("model", 1), ("rules", 3), ("expert", 0))])
  assert crashes == [dict(pilot="model", runs=2, left=3, forward=2),
                     dict(pilot="rules", runs=1, left=3, forward=1),
                     dict(pilot="expert", runs=1, left=0, forward=1)]


def test_fly_against_the_rules_is_paired_scene_by_scene():
  from jaxnav.benchmarks import fly
  rules = np.array([1, 1, 0, 0], bool)
  ours = np.array([[1, 0, 1, 0], [1, 1, 1, 1]], bool)   # two runs over the same four scenes
  row, = fly.against_rules({"model+rules": ours}, rules)
  # differences [0, -1, 1, 0] and [0, 0, 1, 1]: per scene [0, -0.5, 1, 0.5], per run [0, 0.5]
  assert row["pilot"] == "model+rules" and row["runs"] == 2 and row["episodes"] == 4
  assert row["points"] == 25.0
  assert row["se_scenes"] == pytest.approx(100 * np.sqrt(1.25 / 3) / 2, abs=0.01)
  assert row["se_runs"] == pytest.approx(25.0)
  assert (row["better"], row["worse"]) == (3, 1)
  same, = fly.against_rules({"model": rules[None]}, rules)
  assert (same["points"], same["se_scenes"], same["better"], same["worse"]) == (0.0, 0.0, 0, 0)


def test_fly_report_of_another_comparison_is_not_replaced(tmp_path):
  from jaxnav.benchmarks import fly
  from jaxnav.errors import ConfigError
  ours = dict(workdirs=["/runs/s0", "/runs/s1"], which="best", episodes=None, rules_prior=2.0,
              veto=False)
  typed = "s0/dagger/last,s1/dagger/last"    # --workdir as given, resolved in `ours`
  fly.check_report(tmp_path, "tune", ours, False, typed)               # no report yet
  report = tmp_path / "fly_tune.json"
  report.write_text(json.dumps(dict(rows=[], comparison=ours)))
  fly.check_report(tmp_path, "tune", ours, False, typed)               # the same, flown again
  fly.check_report(tmp_path, "unseen", dict(ours, veto=True), False, typed)   # another split
  for other in (dict(ours, workdirs=["/runs/s2"]), dict(ours, veto=True)):
    with pytest.raises(ConfigError, match=r"fly_tune.json' holds the flights of another "
                                          r"comparison \(runs /runs/s0,/runs/s1, or other "
                                          r"options\) than --workdir=s0/dagger/last,s1/.*"
                                          r"--out=DIR.*--overwrite"):
      fly.check_report(tmp_path, "tune", other, False, typed)
    fly.check_report(tmp_path, "tune", other, True, typed)
  for theirs in ('{"rows": []}', '{"rows": [', "[1, 2]"):      # no comparison; cut short; a list
    report.write_text(theirs)
    with pytest.raises(ConfigError, match="another comparison \\(runs not recorded"):
      fly.check_report(tmp_path, "tune", ours, False, typed)
