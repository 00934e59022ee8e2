"""Trust under faults: each test makes one fault (a damaged checkpoint or shard, a kill, two
commands on one workdir, an unwritable or full disk, a failed first run) and checks the wanted
outcome: one line naming the file and a fix that works, nothing else changed (sha256
snapshots), and a rerun that repairs or resumes. Each row is also run once through its CLI."""

import errno
import json
import os
import pathlib
import re
import shutil
import subprocess
import sys

import jax
import numpy as np
import orbax.checkpoint as ocp
import pytest

from conftest import tiny_config
from test_kill_resume import (CONFIG_PY, REPO, TIMEOUT_S, TRAIN, assert_trees_equal, config,
                              finish, one_line_error, start, strip_timing)
from jaxnav import files
from jaxnav.data import dataset
from jaxnav.data import generate as gen
from jaxnav.errors import CheckpointError, DataError, TrainingDiverged, WorkdirBusy
from jaxnav.evaluation import evaluate as evaluation
from jaxnav.pipelines import sweep
from jaxnav.rollout import closed_loop
from jaxnav.training import checkpoint, history, loop, splits

pytestmark = pytest.mark.slow   # whole runs and subprocesses: `pytest -m "not slow"` skips them


# ------------------------------------------------------------------ helpers


def snapshot(folder: pathlib.Path) -> dict[str, str]:
  """{path under folder: sha256} of every file; a link as '-> target' (not followed)."""
  out = {}
  for root, dirs, names in os.walk(folder):
    for n in dirs + names:
      p = pathlib.Path(root) / n
      rel = p.relative_to(folder).as_posix()
      if p.is_symlink():
        out[rel] = "-> " + os.readlink(p)
      elif p.is_file():
        out[rel] = files.sha256(p)
  return out


def flip(path: pathlib.Path, count: int) -> None:
  """Inverts `count` bytes of a file from a third of the way in."""
  data = bytearray(path.read_bytes())
  at = len(data) // 3
  assert len(data) >= at + count, path
  data[at:at + count] = bytes(b ^ 0xFF for b in data[at:at + count])
  path.write_bytes(bytes(data))


def cut(path: pathlib.Path) -> None:
  data = path.read_bytes()
  path.write_bytes(data[:len(data) // 2])


def largest(folder: pathlib.Path) -> pathlib.Path:
  """The largest file under folder (an Orbax checkpoint's array data)."""
  return max((p for p in folder.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)


def command(module: str, *args: str, cwd: pathlib.Path) -> subprocess.CompletedProcess:
  """`python -m module args` in a subprocess sharing this session's compile cache."""
  env = dict(os.environ, PYTHONPATH=str(REPO), TQDM_DISABLE="1",
             JAXNAV_TEST_CACHE=jax.config.jax_compilation_cache_dir)
  return subprocess.run([sys.executable, "-m", module, *args], cwd=cwd, env=env,
                        capture_output=True, text=True, timeout=TIMEOUT_S)


def config_file(folder: pathlib.Path) -> pathlib.Path:
  path = folder / "tiny_config.py"
  path.write_text(CONFIG_PY)
  return path


def error_line(r: subprocess.CompletedProcess) -> str:
  """The one line a failed command prints: 'error: ...', status 1, no traceback (a 'note:'
  line before it is allowed)."""
  lines = [l for l in r.stderr.splitlines() if l.strip() and not l.startswith("note: ")]
  assert r.returncode == 1 and len(lines) == 1 and lines[0].startswith("error: "), r.stderr[-3000:]
  return lines[0]


def metrics_of(wd: pathlib.Path) -> list[dict]:
  return [strip_timing(m) for m in history.read_metrics(wd / history.METRICS_FILE)]


@pytest.fixture(scope="module")
def trained(tiny_dataset, tmp_path_factory):
  """A finished tiny run (6 epochs, a checkpoint after each: latest/35 and latest/42 kept)."""
  wd = tmp_path_factory.mktemp("faults") / "trained"
  wd.mkdir()
  (wd / "dataset").symlink_to(tiny_dataset, target_is_directory=True)
  loop.train(config(TRAIN), wd, progress=False)
  assert checkpoint.good_steps(wd, "latest") == [42, 35]
  return wd


def copy_run(src: pathlib.Path, tmp_path: pathlib.Path) -> pathlib.Path:
  wd = tmp_path / "wd"
  shutil.copytree(src, wd, symlinks=True)
  return wd


def step_dir(wd: pathlib.Path, which: str, step: int | None = None) -> pathlib.Path:
  step = checkpoint.good_steps(wd, which)[0] if step is None else step
  return checkpoint.ckpt_dir(wd) / which / str(step)


# ------------------------------------------------------------------ 1: a damaged best checkpoint


def test_a_damaged_best_checkpoint_is_named_before_use_and_the_previous_good_offered(trained,
                                                                                     tmp_path):
  """128 bytes flipped in a params file of best: evaluate used to report accuracy 0 from NaN
  weights. It must name the file, offer the previous good checkpoint, and write nothing."""
  wd = copy_run(trained, tmp_path)
  best, latest = step_dir(wd, "best"), step_dir(wd, "latest")
  bad = largest(best / "params")
  flip(bad, 128)
  before = snapshot(wd)
  err = error_line(command("jaxnav.evaluate", f"--workdir={wd}", cwd=tmp_path))
  assert f"checkpoint '{best}' is damaged: '{bad}' differs from the sha256 written with it" in err
  assert f"the previous good checkpoint is '{latest}' (the 'latest' one, verified): pass " \
         "--which=latest" in err, err
  assert snapshot(wd) == before                       # no eval/, nothing else changed
  _, params, _, _ = checkpoint.load_model(wd, "latest")   # the one offered is good
  assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(params))
  with pytest.raises(CheckpointError, match=re.escape(f"'{bad}' differs")):
    checkpoint.load_meta(wd, "best")


# ------------------------------------------------------------------ 2: a damaged latest checkpoint


def test_a_damaged_latest_checkpoint_resumes_from_the_one_before(trained, tmp_path):
  """64 bytes flipped in the optimizer state of latest: the resume used to train on it (NaN
  loss). It must fall back to the newest intact checkpoint, saying so, and end as the
  undamaged run did."""
  wd = copy_run(trained, tmp_path)
  newest, before_it = (step_dir(wd, "latest", s) for s in (42, 35))
  bad = largest(newest / "train")                      # the optimizer state
  flip(bad, 64)
  data = snapshot(wd / "dataset")
  run_files = {n: files.sha256(checkpoint.ckpt_dir(wd) / n)
               for n in (checkpoint.CONFIG_FILE, checkpoint.ACTIONS_FILE)}
  log = tmp_path / "resume.log"
  out = finish(start("jaxnav.train", wd, TRAIN, log), log)
  assert (f"checkpoint '{newest}' is damaged: '{bad}' differs from the sha256 written with it"
          in out), out[-3000:]
  assert f"resuming from the newest intact checkpoint, '{before_it}' (epoch 5)" in out
  assert metrics_of(wd) == metrics_of(trained)
  for which in checkpoint.WHICH:
    assert_trees_equal(checkpoint.load_model(wd, which)[1],
                       checkpoint.load_model(trained, which)[1])
  assert checkpoint.good_steps(wd, "latest") == [42, 35]
  assert snapshot(wd / "dataset") == data
  assert {n: files.sha256(checkpoint.ckpt_dir(wd) / n) for n in run_files} == run_files


def test_a_diverged_run_names_only_a_verified_checkpoint(trained, tiny_dataset, tmp_path,
                                                         monkeypatch, capsys):
  wd = copy_run(trained, tmp_path)
  newest, before_it = (step_dir(wd, "latest", s) for s in (42, 35))

  def diverge(step_fn, state, split, batches, first_step, bar, mesh=None):
    if damage_newest:                                  # damaged after the resume read it
      flip(largest(newest / "train"), 64)
    raise TrainingDiverged(f"loss is nan at step {first_step + 1}")

  monkeypatch.setattr(loop, "train_epoch", diverge)
  more = config(dict(TRAIN, **{"train.epochs": 7}))
  damage_newest = False
  err = one_line_error(lambda: loop.train(more, wd, progress=False), capsys)
  assert f"The last good checkpoint, '{newest}' (verified), is kept" in err, err
  damage_newest = True
  err = one_line_error(lambda: loop.train(more, wd, progress=False), capsys)
  assert f"The last good checkpoint, '{before_it}' (verified), is kept" in err, err
  fresh = tmp_path / "fresh"
  fresh.mkdir()
  (fresh / "dataset").symlink_to(tiny_dataset, target_is_directory=True)
  damage_newest = False
  err = one_line_error(lambda: loop.train(config(TRAIN), fresh, progress=False), capsys)
  assert "No checkpoint of this run" in err and "is verified" in err and "step 0" not in err


# ------------------------------------------------------------------ 3: a truncated Orbax file


def test_a_truncated_orbax_file_is_one_line_naming_it(trained, tmp_path, monkeypatch):
  """It used to be ~240 lines of Orbax and asyncio tracebacks (TensorStore raises a bare
  Exception)."""
  wd = copy_run(trained, tmp_path)
  best = step_dir(wd, "best")
  bad = largest(best / "params")
  cut(bad)
  before = snapshot(wd)
  err = error_line(command("jaxnav.fly", f"--workdir={wd}", "--episodes=1", cwd=tmp_path))
  assert f"checkpoint '{best}' is damaged: '{bad}' differs from the sha256" in err, err
  assert snapshot(wd) == before
  # without its files.sha256.json, what Orbax raises is a CheckpointError naming the directory
  (best / checkpoint.DIGESTS).unlink()
  with pytest.raises(CheckpointError, match=re.escape(f"checkpoint '{best}' cannot be read (")):
    checkpoint.load_model(wd, "best")

  def bare(*args, **kwargs):
    raise Exception("Encountered error while reading array index")   # what TensorStore raises
  monkeypatch.setattr(ocp.CheckpointManager, "restore", bare)
  with pytest.raises(CheckpointError, match=re.escape(f"checkpoint '{step_dir(wd, 'latest')}' "
                                                      "cannot be read (Encountered error")):
    checkpoint.load_model(wd, "latest")


# ------------------------------------------------------------------ 4: a damaged shard


def test_damaged_or_missing_shards_are_rebuilt_byte_for_byte_by_following_the_advice(
    tiny_dataset, tmp_path):
  """A shard flipped, cut or deleted: `generate` on the finished dataset used to exit 0
  without a look, and the error's advice ("delete it and rerun generate") left the shard
  missing. The error's advice now works: generate checks every shard and rebuilds them."""
  wd = tmp_path / "wd"
  out = wd / "dataset"
  shutil.copytree(tiny_dataset, out)
  before = snapshot(out)
  hurt = {"val-00001.npz": lambda p: flip(p, 64), "train-00000.npz": cut,
          "test-00001.npz": pathlib.Path.unlink}
  for name, how in hurt.items():
    how(out / name)
    with pytest.raises(DataError) as e:
      dataset.load_split(out, name.split("-")[0])
    assert f"shard '{out / name}'" in str(e.value), e.value
    assert "rerun the command that wrote it with the same config and --workdir" in str(e.value)
  log = tmp_path / "generate.log"
  said = finish(start("jaxnav.generate", wd, {}, log), log)    # what the message says to do
  for name, state in (("val-00001.npz", "damaged"), ("train-00000.npz", "damaged"),
                      ("test-00001.npz", "missing")):
    assert f"shard '{out / name}' is {state}" in said, said
  assert snapshot(out) == before
  for split in dataset.SPLITS:
    dataset.load_split(out, split)


# ------------------------------------------------------------------ 5: killed before the picture


def test_a_dataset_killed_after_its_manifest_gets_its_picture_on_the_rerun(tiny_dataset, tmp_path):
  wd = tmp_path / "wd"
  out = wd / "dataset"
  shutil.copytree(tiny_dataset, out)
  before = snapshot(out)
  (out / "overview.png").unlink()                     # what a kill after manifest.json leaves
  log = tmp_path / "generate.log"
  said = finish(start("jaxnav.generate", wd, {}, log), log)
  assert f"overview picture: {out / 'overview.png'}" in said
  assert snapshot(out) == before                      # the same picture, nothing else changed


# ------------------------------------------------------------------ 6: two commands, one workdir

HOLD = """import sys
from jaxnav import files
with files.workdir_lock(sys.argv[1]):
  print("held", flush=True)
  sys.stdin.read()
"""


def test_a_workdir_is_written_by_one_command_at_a_time(trained, tmp_path):
  """Two `jaxnav.train` on one workdir used to both run, logging every epoch twice. Every
  command that writes a workdir is refused while another holds it, naming its pid; a lock
  left by a killed command is taken over, saying so."""
  wd = copy_run(trained, tmp_path)
  env = dict(os.environ, PYTHONPATH=str(REPO))
  holder = subprocess.Popen([sys.executable, "-c", HOLD, str(wd)], env=env,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE)
  try:
    assert holder.stdout.readline() == b"held\n"
    before = snapshot(wd)
    err = error_line(command("jaxnav.train", f"--config={config_file(tmp_path)}",
                             f"--workdir={wd}", *(f"--config.{k}={v}" for k, v in TRAIN.items()),
                             cwd=tmp_path))
    assert f"'{wd}' is being written by another command (pid {holder.pid} on host" in err, err
    for write in (lambda: loop.train(config(TRAIN), wd, progress=False),
                  lambda: gen.generate(tiny_config(), wd / "dataset", progress=False),
                  lambda: evaluation.evaluate(wd, progress=False),
                  lambda: closed_loop.fly(wd, episodes=1, progress=False),
                  lambda: sweep.run_sweep(tiny_config(), [{}], wd, progress=False)):
      with pytest.raises(WorkdirBusy, match=f"pid {holder.pid} "):
        write()
    assert snapshot(wd) == before
  finally:
    holder.kill()
    holder.wait()
  r = command("jaxnav.generate", f"--config={config_file(tmp_path)}", f"--workdir={wd}",
              cwd=tmp_path)
  assert r.returncode == 0, r.stderr[-3000:]
  assert re.search(f"took over the lock '{re.escape(str(wd / '.lock'))}' of pid {holder.pid} "
                   ".*ended without releasing it", r.stderr), r.stderr
  assert not (wd / files.LOCK_FILE).exists()


def test_the_workdir_lock_is_reentrant_within_a_process(tiny_dataset, tmp_path):
  """DAgger trains in-process while it holds its workdir: the same process takes it again."""
  wd = tmp_path / "wd"
  wd.mkdir()
  (wd / "dataset").symlink_to(tiny_dataset, target_is_directory=True)
  other = [sys.executable, "-c", f"from jaxnav import files\nfiles.workdir_lock({str(wd)!r})"
           ".__enter__()"]
  with files.workdir_lock(wd):
    with files.workdir_lock(wd):
      gen.generate(tiny_config(), wd / "dataset", progress=False)   # takes it a third time
    assert (wd / files.LOCK_FILE).is_file()           # still held by the outer block
    r = subprocess.run(other, env=dict(os.environ, PYTHONPATH=str(REPO)), capture_output=True,
                       text=True, timeout=TIMEOUT_S)
    assert r.returncode != 0 and f"pid {os.getpid()} " in r.stderr, r.stderr
  assert not (wd / files.LOCK_FILE).exists()


# ------------------------------------------------------------------ 7: two writers of one file

def test_racing_writers_of_one_file_never_share_a_temporary(tmp_path):
  """400 writes of one file from 8 threads and 2 processes at once: every write succeeds, the
  file ends whole (one writer's payload, never a mix) and no temporary is left."""
  import concurrent.futures
  target = tmp_path / "report.json"
  payloads = [(f"{i:03d}" * 2000).encode() for i in range(400)]
  other = subprocess.Popen(   # a second process racing on the same file
      [sys.executable, "-c", "import sys; from jaxnav import files\n"
       "for i in range(200): files.atomic_write(sys.argv[1], (f'p{i:02d}' * 1500).encode())",
       str(target)], env=dict(os.environ, PYTHONPATH=str(REPO)))
  with concurrent.futures.ThreadPoolExecutor(8) as pool:
    list(pool.map(lambda b: files.atomic_write(target, b), payloads))
  assert other.wait(timeout=TIMEOUT_S) == 0
  text = target.read_bytes()
  assert text in payloads or text in {(f"p{i:02d}" * 1500).encode() for i in range(200)}
  assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]


# ------------------------------------------------------------------ 8: a typo in any command

def test_a_typo_in_generate_is_one_line_naming_the_field_and_mjx_says_nothing(tmp_path):
  r = command("jaxnav.generate", f"--config={config_file(tmp_path)}", f"--workdir={tmp_path / 'wd'}",
              "--config.data.num_episode=6", cwd=tmp_path)
  err = error_line(r)
  assert "'data.num_episode'" in err and "did you mean 'data.num_episodes'" in err, err
  assert "Failed to import" not in r.stderr + r.stdout      # MJX's optional Warp backend
  assert not (tmp_path / "wd").exists()


# ------------------------------------------------------------------ 9: bad paths, full disks


def test_a_missing_config_or_a_file_for_a_workdir_is_one_line(tmp_path, capsys):
  wd = tmp_path / "wd"
  err = error_line(command("jaxnav.train", "--config=missing.py", f"--workdir={wd}",
                           cwd=tmp_path))
  assert "--config=missing.py: no such file 'missing.py'" in err, err
  assert not wd.exists()
  afile = tmp_path / "afile"
  afile.write_text("mine")
  err = error_line(command("jaxnav.train", f"--config={config_file(tmp_path)}",
                           f"--workdir={afile}", cwd=tmp_path))
  assert f"'{afile}' is a file, not a folder; pass a folder as --workdir" in err, err
  for write in (lambda: gen.generate(tiny_config(), afile / "dataset", progress=False),
                lambda: loop.train(tiny_config(), afile / "sub", progress=False),
                lambda: evaluation.evaluate(afile, progress=False),
                lambda: closed_loop.fly(afile, progress=False)):
    err = one_line_error(write, capsys)
    assert f"'{afile}'" in err, err
  assert afile.read_text() == "mine"


def test_the_compile_cache_folder_is_chosen_made_or_refused_with_a_note(tmp_path, capsys):
  from jaxnav import cli
  home = tmp_path / "cache"
  assert cli.compile_cache_folder({"XDG_CACHE_HOME": str(home)}) == str(home / "jaxnav" / "jit")
  assert (home / "jaxnav" / "jit").is_dir()
  mine = tmp_path / "mine"
  assert cli.compile_cache_folder({"JAXNAV_JIT_CACHE": str(mine)}) == str(mine)
  assert cli.compile_cache_folder({"JAXNAV_JIT_CACHE": ""}) is None        # turned off
  capsys.readouterr()
  afile = tmp_path / "afile"
  afile.write_text("mine")
  assert cli.compile_cache_folder({"JAXNAV_JIT_CACHE": str(afile / "jit")}) is None
  err = capsys.readouterr().err
  assert err.startswith("note: no compile cache (") and f"'{afile}' is a file" in err, err
  assert "JAXNAV_JIT_CACHE" in err and afile.read_text() == "mine"


def test_an_unwritable_workdir_is_named_before_any_compute(trained, tmp_path, monkeypatch, capsys):
  wd = copy_run(trained, tmp_path)
  real_open = os.open
  read_only = []                                        # folders whose files cannot be made

  def guarded_open(path, flags, *args, **kwargs):
    if flags & (os.O_WRONLY | os.O_RDWR) and any(pathlib.Path(path).is_relative_to(f)
                                                 for f in read_only):
      raise OSError(errno.EROFS, "Read-only file system", str(path))
    return real_open(path, flags, *args, **kwargs)

  def compute(*args, **kwargs):
    raise AssertionError("compute started before the output folder was checked")

  monkeypatch.setattr(os, "open", guarded_open)
  monkeypatch.setattr(splits, "load_splits", compute)
  monkeypatch.setattr(closed_loop.flights, "fly", compute)
  before = snapshot(wd)
  read_only[:] = [wd / "eval", wd / "fly"]
  for folder, write in ((wd / "eval", lambda: evaluation.evaluate(wd, progress=False)),
                        (wd / "fly", lambda: closed_loop.fly(wd, episodes=1, progress=False))):
    err = one_line_error(write, capsys)
    assert f"Read-only file system '{folder}'; choose a writable --workdir" in err, err
  new = tmp_path / "new"
  read_only[:] = [new]
  for write in (lambda: loop.train(config(TRAIN), new, progress=False),
                lambda: gen.generate(tiny_config(), new / "dataset", progress=False)):
    err = one_line_error(write, capsys)
    assert f"Read-only file system '{new}'; choose a writable --workdir" in err, err
  assert not [p for p in new.rglob("*")]             # nothing was written there
  assert {k: v for k, v in snapshot(wd).items()
          if not k.startswith(("eval", "fly"))} == before


def test_a_full_disk_is_one_line_and_the_rerun_resumes(trained, tiny_dataset, tmp_path,
                                                       monkeypatch, capsys):
  wd = tmp_path / "wd"
  wd.mkdir()
  (wd / "dataset").symlink_to(tiny_dataset, target_is_directory=True)
  real_write = files.atomic_write
  full_at = checkpoint.ckpt_dir(wd) / "latest" / "14" / checkpoint.DIGESTS

  def full(path, payload, own=False):
    if pathlib.Path(path) == full_at:     # the disk fills while the second checkpoint is written
      raise OSError(errno.ENOSPC, "No space left on device", str(path))
    return real_write(path, payload, own)

  monkeypatch.setattr(files, "atomic_write", full)
  err = one_line_error(lambda: loop.train(config(TRAIN), wd, progress=False), capsys)
  assert (f"No space left on device '{full_at}'; free some space and rerun the same command: "
          "it resumes") in err, err
  assert not (wd / files.LOCK_FILE).exists()
  monkeypatch.undo()
  loop.train(config(TRAIN), wd, progress=False)
  said = capsys.readouterr().err
  assert (f"checkpoint '{full_at.parent}' is damaged: it has no {checkpoint.DIGESTS}" in said
          and f"resuming from the newest intact checkpoint, '{full_at.parent.parent / '7'}'"
          in said), said
  assert metrics_of(wd) == metrics_of(trained)
  assert_trees_equal(checkpoint.load_model(wd, "latest")[1],
                     checkpoint.load_model(trained, "latest")[1])


# ------------------------------------------------------------------ 12: a failed first run


def test_a_workdir_with_no_finished_work_takes_the_corrected_config(tiny_dataset, tmp_path,
                                                                   monkeypatch):
  wd = tmp_path / "wd"
  out = wd / "dataset"
  wrong = tiny_config()
  wrong.data.steps_per_episode = 20

  def fails(cfg):
    raise DataError("the simulated failure of a first run")

  monkeypatch.setattr(gen, "Env", fails)
  with pytest.raises(DataError, match="simulated failure"):
    gen.generate(wrong, out, progress=False)
  assert sorted(os.listdir(out)) == ["config.json"]      # what the failed run leaves
  monkeypatch.undo()
  log = tmp_path / "generate.log"
  said = finish(start("jaxnav.generate", wd, {}, log), log)
  assert f"'{out}' held no shard of the config in its config.json: replaced by this config" in said
  # the shared dataset also holds exported scenes and the flights other tests flew beside it
  want = {k: v for k, v in snapshot(tiny_dataset).items()
          if not k.startswith(("scenes", "flights"))}
  assert snapshot(out) == want
  # a training run that failed before its first checkpoint leaves only its run files
  names = dataset.manifest(out)["action_names"]
  checkpoint.write_run_files(wd, wrong, names)
  checkpoint.write_run_files(wd, tiny_config(), names)     # not refused: replaced
  assert json.loads((checkpoint.ckpt_dir(wd) / checkpoint.CONFIG_FILE).read_text())["data"][
      "steps_per_episode"] == tiny_config().data.steps_per_episode
  ck = checkpoint.Checkpointer(wd)
  ck.save_best(jax.tree_util.tree_map(np.zeros_like, {"w": np.ones(3, np.float32)}),
               dict(step=1, epoch=1))
  ck.close()
  with pytest.raises(CheckpointError, match="different config"):     # one with a checkpoint is
    checkpoint.write_run_files(wd, wrong, names)


def test_a_run_config_edited_at_its_own_layout_version_is_named_with_its_fields(tmp_path):
  """A run's config.json that lacks a field, or holds a value its check refuses, at the layout
  version it names (no migration fills it) is one CheckpointError naming the file, the fields
  and the fix, when a run resumes on it or a command loads it, not an AttributeError later."""
  names = ["hover", "forward"]
  checkpoint.write_run_files(tmp_path, tiny_config(), names)
  path = checkpoint.ckpt_dir(tmp_path) / checkpoint.CONFIG_FILE
  saved = json.loads(path.read_text())
  del saved["train"]["seq_len"]
  saved["model"]["backbone"] = "resnet_9000"
  path.write_text(json.dumps(saved))
  for attempt in (lambda: checkpoint.read_run_files(tmp_path),
                  lambda: checkpoint.write_run_files(tmp_path, tiny_config(), names)):
    with pytest.raises(CheckpointError) as e:
      attempt()
    said = str(e.value)
    assert f"'{path}'" in said and "train.seq_len" in said and "model.backbone" in said
    assert "--workdir" in said                                # the fix
  assert "seq_len" not in json.loads(path.read_text())["train"]   # nothing overwritten
