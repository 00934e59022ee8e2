"""Long commands killed (SIGKILL) mid-run and rerun equal uninterrupted runs; damaged files
either resume correctly or fail with one line that names the file and the fix."""

import json
import os
import pathlib
import re
import shutil
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

from conftest import tiny_config
from jaxnav.data import dataset
from jaxnav.data.generate import generate
from jaxnav.errors import DataError
from jaxnav import cli
from jaxnav.pipelines import sweep
from jaxnav.training import checkpoint, history, loop

pytestmark = pytest.mark.slow   # whole runs and subprocesses: `pytest -m "not slow"` skips them

REPO = pathlib.Path(__file__).resolve().parents[1]
TIMEOUT_S = 300           # any wait on a command fails the test after this, never hangs
# A config file for the commands: the tests' tiny config, changed by --config.x=y overrides.
# Importing conftest also points the command's JAX at this session's compile cache
# (JAXNAV_TEST_CACHE, passed on by `start`), so it loads what the tests compiled.
CONFIG_PY = f"""import sys
sys.path.insert(0, {str(REPO / 'tests')!r})
from conftest import tiny_config


def get_config():
  return tiny_config()
"""
# 4 batches of 3 worlds, so the kill after the first one lands with 3 to go; the compiled
# programs are those of the session's tiny dataset (the same worlds per batch and steps).
GENERATE = {"data.num_episodes": 12}
# 6 epochs of 7 steps, a checkpoint after each: the kill after the first leaves 5 to go.
TRAIN = {"train.epochs": 6, "train.checkpoint_every_epochs": 1}


def config(overrides: dict):
  return sweep.apply_overrides(tiny_config(), overrides)


def start(module: str, workdir: pathlib.Path, overrides: dict, log: pathlib.Path):
  """`python -m module` on the tiny config in a subprocess sharing this session's compile cache."""
  cfg_file = workdir.parent / "tiny_config.py"
  cfg_file.write_text(CONFIG_PY)
  env = dict(os.environ, PYTHONPATH=str(REPO),
             JAXNAV_TEST_CACHE=jax.config.jax_compilation_cache_dir)
  args = [sys.executable, "-m", module, f"--config={cfg_file}", f"--workdir={workdir}",
          *(f"--config.{k}={v}" for k, v in overrides.items())]
  with open(log, "w") as f:
    return subprocess.Popen(args, cwd=workdir.parent, env=env, stdout=f, stderr=subprocess.STDOUT)


def finish(proc, log: pathlib.Path) -> str:
  try:
    proc.wait(timeout=TIMEOUT_S)
  except subprocess.TimeoutExpired:
    proc.kill()
    proc.wait()
  out = log.read_text()
  assert proc.returncode == 0, out[-3000:]
  return out


def kill_when(proc, ready, log: pathlib.Path) -> None:
  """SIGKILLs proc as soon as ready() holds (polled every 20 ms)."""
  deadline = time.monotonic() + TIMEOUT_S
  while not ready():
    if proc.poll() is not None:
      pytest.fail(f"the command ended (status {proc.returncode}) before the kill point:\n"
                  + log.read_text()[-3000:])
    if time.monotonic() > deadline:
      proc.kill()
      proc.wait()
      pytest.fail(f"no kill point after {TIMEOUT_S} s:\n" + log.read_text()[-3000:])
    time.sleep(0.02)
  proc.send_signal(signal.SIGKILL)
  proc.wait(timeout=TIMEOUT_S)


def assert_trees_equal(a, b):
  assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
  for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def strip_timing(m: dict) -> dict:
  """m (metrics, or a checkpoint's meta holding them) without its wall-clock fields."""
  return {k: strip_timing(v) if isinstance(v, dict) else v for k, v in m.items()
          if not k.startswith("time/") and "per_s" not in k}


# ------------------------------------------------------------------ generate


def test_killed_generate_resumes_to_identical_shards(tmp_path):
  ref = tmp_path / "ref" / "dataset"
  generate(config(GENERATE), ref, progress=False)
  want = dataset.manifest(ref)
  assert len(list(ref.glob("batch-*.json"))) == 4

  wd = tmp_path / "killed"
  wd.mkdir()
  out = wd / "dataset"
  proc = start("jaxnav.generate", wd, GENERATE, tmp_path / "killed.log")
  kill_when(proc, lambda: (out / "batch-00000.json").is_file(), tmp_path / "killed.log")
  assert proc.returncode == -signal.SIGKILL
  assert not (out / dataset.MANIFEST).exists()                      # really killed mid-run
  assert len(list(out.glob("batch-*.json"))) < 4
  kept = {p.name: p.stat().st_mtime_ns for p in out.glob("*.npz")
          if (out / f"batch-{p.stem[-5:]}.json").is_file()}         # finished batches' shards
  assert kept

  log = tmp_path / "resumed.log"
  finish(start("jaxnav.generate", wd, GENERATE, log), log)
  assert (out / dataset.MANIFEST).read_bytes() == (ref / dataset.MANIFEST).read_bytes()
  got = dataset.manifest(out)["shards"]
  assert [s["sha256"] for s in got] == [s["sha256"] for s in want["shards"]]
  for s in want["shards"]:
    assert (out / s["file"]).read_bytes() == (ref / s["file"]).read_bytes(), s["file"]
  for p in ref.glob("batch-*.json"):
    assert (out / p.name).read_bytes() == p.read_bytes()
  assert sorted(p.name for p in out.glob("*.npz")) == sorted(s["file"] for s in want["shards"])
  assert {n: (out / n).stat().st_mtime_ns for n in kept} == kept    # verified and kept, not redone


# ------------------------------------------------------------------ train


@pytest.fixture(scope="module")
def killed_run(tiny_dataset, tmp_path_factory):
  """An uninterrupted 6-epoch run, and the same command killed after its first checkpoint,
  its metrics.jsonl left with a line cut mid-write, then rerun to the end."""
  root = tmp_path_factory.mktemp("kill")
  ref, wd = root / "ref", root / "killed"
  for d in (ref, wd):
    d.mkdir()
    (d / "dataset").symlink_to(tiny_dataset, target_is_directory=True)
  res = loop.train(config(TRAIN), ref, progress=False)

  latest = checkpoint.ckpt_dir(wd) / "latest"
  proc = start("jaxnav.train", wd, TRAIN, root / "killed.log")
  kill_when(proc, lambda: latest.is_dir() and any(p.name.isdigit() for p in latest.iterdir()),
            root / "killed.log")
  killed = dict(meta=checkpoint.load_meta(wd, "latest"),
                epochs=len(history.read_metrics(wd / history.METRICS_FILE)))
  with (wd / history.METRICS_FILE).open("a") as f:   # what a kill inside f.write leaves
    f.write(json.dumps(res["final"])[:40])
  log = finish(start("jaxnav.train", wd, TRAIN, root / "resumed.log"), root / "resumed.log")
  return dict(ref=ref, wd=wd, res=res, killed=killed, log=log)


def test_killed_train_resumes_to_identical_metrics_and_params(killed_run):
  ref, wd, killed = killed_run["ref"], killed_run["wd"], killed_run["killed"]
  final = killed_run["res"]["step"]
  assert 0 < killed["meta"]["step"] < final and killed["epochs"] < 6   # really killed mid-run
  assert f"resuming after epoch {killed['meta']['epoch']}" in killed_run["log"]
  ma = [strip_timing(m) for m in history.read_metrics(ref / history.METRICS_FILE)]
  mb = [strip_timing(m) for m in history.read_metrics(wd / history.METRICS_FILE)]
  assert [m["epoch"] for m in mb] == list(range(1, 7)) and ma == mb
  for which in checkpoint.WHICH:
    _, pa, _, _ = checkpoint.load_model(ref, which)
    _, pb, _, _ = checkpoint.load_model(wd, which)
    assert_trees_equal(pa, pb)
    assert strip_timing(checkpoint.load_meta(ref, which)) == strip_timing(
        checkpoint.load_meta(wd, which))
  assert checkpoint.load_meta(wd, "latest")["step"] == final


def test_a_best_checkpoint_newer_than_latest_leaves_the_one_before_on_resume(killed_run, tmp_path):
  """Killed between saving best/N and latest/N: the resume from latest/N-1 drops best/N, and
  the best it knows (N-1's) must still be there, also for a run resumed with fewer epochs.
  Two latest checkpoints are kept (a damaged one falls back to the one before), so the best
  the older of them knows is kept as well."""
  state = killed_run["res"]["state"]
  ck = checkpoint.Checkpointer(tmp_path)
  ck.save_best(state.params, dict(epoch=1, step=7))
  ck.save_latest(state, dict(epoch=1, step=7))
  ck.save_best(state.params, dict(epoch=2, step=14))     # the kill comes before latest/14
  ck.drop_best_after(7)                                   # what the resume does first
  assert ck.best.all_steps() == [7]
  ck.save_best(state.params, dict(epoch=2, step=14))
  ck.save_latest(state, dict(epoch=2, step=14))
  assert ck.best.all_steps() == [7, 14] and ck.latest.all_steps() == [7, 14]
  ck.save_latest(state, dict(epoch=3, step=21))           # epoch 3 is no better
  assert ck.best.all_steps() == [14] and ck.latest.all_steps() == [14, 21]
  ck.close()


def damage(path: pathlib.Path, how: str) -> None:
  """Cuts a file to half its bytes ('cut') or overwrites it with garbage ('garbage')."""
  data = path.read_bytes()
  path.write_bytes(data[:len(data) // 2] if how == "cut" else b"\x00\xffgarbage" * 7)


def damage_folder(folder: pathlib.Path, how: str) -> None:
  """Damages every file of a checkpoint directory ('cut', 'garbage') or empties it ('emptied')."""
  if how == "emptied":
    shutil.rmtree(folder)
    folder.mkdir()
  for p in folder.rglob("*"):
    if p.is_file():
      damage(p, how)


def one_line_error(fn, capsys) -> str:
  """What a command prints when fn() fails: 'error: ...' and status 1, no traceback."""
  assert cli.run_cli(fn) == 1
  err = capsys.readouterr().err
  assert err.startswith("error: ") and "Traceback" not in err, err
  return err


@pytest.mark.parametrize("how", ["cut", "garbage", "emptied"])
def test_damaged_checkpoints_fail_naming_them(killed_run, tmp_path, how, capsys):
  """A damaged best names the latest as the previous good checkpoint; with every latest one
  damaged too, a resume fails naming them (one with a good one to fall back to resumes from
  it: tests/test_faults.py)."""
  wd = tmp_path / "wd"
  shutil.copytree(killed_run["wd"], wd, symlinks=True)
  latest = checkpoint.ckpt_dir(wd) / "latest"
  step_dirs = [latest / str(s) for s in checkpoint.good_steps(wd, "latest")]
  best_dir = checkpoint.ckpt_dir(wd) / "best" / str(checkpoint.load_meta(wd, "best")["step"])
  assert len(step_dirs) == checkpoint.KEEP_LATEST
  damage_folder(best_dir, how)
  with pytest.raises(checkpoint.CheckpointError,
                     match=re.escape(f"checkpoint '{best_dir}' ") + "(is damaged|cannot be read).*"
                     + re.escape(f"'{step_dirs[0]}' (the 'latest' one, verified): pass "
                                 "--which=latest")):
    checkpoint.load_meta(wd, "best")
  capsys.readouterr()                  # a note that the emptied one is used unverified
  for d in step_dirs:
    damage_folder(d, how)
  err = one_line_error(lambda: loop.train(config(TRAIN), wd, progress=False), capsys)
  assert all(f"'{d}'" in err for d in step_dirs), err
  assert f"delete the folder '{latest}' and rerun the same" in err, err
  with pytest.raises(checkpoint.CheckpointError,
                     match=re.escape(str(step_dirs[0])) + ".*no intact checkpoint is left"):
    checkpoint.load_model(wd, "latest")


def test_damaged_run_files_beside_the_checkpoints_fail_naming_them(killed_run, tmp_path, capsys):
  wd = tmp_path / "wd"
  shutil.copytree(killed_run["wd"], wd, symlinks=True)
  for name in (checkpoint.CONFIG_FILE, checkpoint.ACTIONS_FILE):
    damage(checkpoint.ckpt_dir(wd) / name, "cut")
  err = one_line_error(lambda: loop.train(config(TRAIN), wd, progress=False), capsys)
  assert f"'{checkpoint.ckpt_dir(wd) / checkpoint.CONFIG_FILE}' is damaged" in err
  assert f"delete '{checkpoint.ckpt_dir(wd)}'" in err
  with pytest.raises(checkpoint.CheckpointError, match="config.json' is damaged.*delete"):
    checkpoint.load_model(wd)


def test_metrics_lines_cut_by_a_kill_are_dropped_others_fail(tmp_path):
  path = tmp_path / history.METRICS_FILE
  lines = [json.dumps({"epoch": e, "val/macro_f1": 0.5}) for e in (1, 2)]
  path.write_text("\n".join(lines) + "\n" + lines[1][:9])
  assert [m["epoch"] for m in history.read_metrics(path)] == [1, 2]
  path.write_bytes(lines[0].encode() + b"\n\xff\xfe\x00garbage\n" + lines[1].encode() + b"\n")
  with pytest.raises(DataError, match=re.escape(f"line 2 of '{path}' is damaged") + ".*delete"):
    history.read_metrics(path)


def test_reports_and_pictures_are_replaced_whole_or_not_at_all(tmp_path, monkeypatch):
  """Every JSON report, table and PNG goes through one temporary file and a rename: a kill
  while one is rewritten leaves the previous version, never a cut-off file."""
  import cv2  # pylint: disable=import-outside-toplevel
  from jaxnav import files  # pylint: disable=import-outside-toplevel
  from jaxnav.evaluation import plots  # pylint: disable=import-outside-toplevel

  def figure():
    fig, ax = plots.plt.subplots(figsize=(2, 2))
    ax.plot([0, 1], [1, 0])
    return fig

  report, table, png = tmp_path / "eval" / "val.json", tmp_path / "results.csv", tmp_path / "p.png"
  report.parent.mkdir()
  files.write_json(report, {"split": "val", "accuracy": 0.5}, sort_keys=False)
  assert list(json.loads(report.read_text())) == ["split", "accuracy"]   # a person's order kept
  sweep.write_tables([{"name": "a"}], tmp_path, "t")
  plots.save_figure(figure(), png)
  old = {p: p.read_bytes() for p in (report, table, png)}
  assert cv2.imdecode(np.frombuffer(old[png], np.uint8), cv2.IMREAD_COLOR).shape[2] == 3

  def killed(fd):    # the new bytes are in the temporary file, not yet renamed over the old
    raise KeyboardInterrupt("killed")
  monkeypatch.setattr(os, "fsync", killed)
  for write in (lambda: files.write_json(report, {"split": "test"}),
                lambda: sweep.write_tables([{"name": "b"}], tmp_path, "t"),
                lambda: plots.save_figure(figure(), png)):
    with pytest.raises(KeyboardInterrupt):
      write()
  assert {p: p.read_bytes() for p in old} == old
  assert not [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]   # no temporary left


# ------------------------------------------------------------------ dataset files


@pytest.mark.parametrize("how", ["cut", "garbage", "not a manifest"])
def test_a_damaged_dataset_manifest_is_named_and_rebuilt(tiny_dataset, tmp_path, how):
  copy = tmp_path / "dataset"
  shutil.copytree(tiny_dataset, copy)
  path = copy / dataset.MANIFEST
  if how == "not a manifest":
    path.write_text("[]\n")
  else:
    damage(path, how)
  with pytest.raises(DataError, match=re.escape(f"'{path}' is damaged") + ".*rerun .*generate"):
    dataset.load_split(copy, "train")
  stamps = {p.name: p.stat().st_mtime_ns for p in copy.glob("*.npz")}
  generate(tiny_config(), copy, progress=False)    # what `generate` or `train` do next
  assert path.read_bytes() == (tiny_dataset / dataset.MANIFEST).read_bytes()
  assert {p.name: p.stat().st_mtime_ns for p in copy.glob("*.npz")} == stamps   # not redone


def test_a_damaged_dataset_config_fails_naming_it(tiny_dataset, tmp_path):
  copy = tmp_path / "dataset"
  shutil.copytree(tiny_dataset, copy)
  damage(copy / "config.json", "cut")
  with pytest.raises(DataError, match=re.escape(f"'{copy / 'config.json'}' is damaged")
                     + ".*delete the folder"):
    generate(tiny_config(), copy, progress=False)
