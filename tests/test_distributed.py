"""Jobs of two CPU processes (`python -m jaxnav.launch`, jax.distributed, gloo) compute what one
process does: the same dataset byte for byte, the same training within float tolerance, the
same flights; one process killed stops the other naming it, and the rerun resumes."""

import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

from conftest import tiny_config
from jaxnav import distributed, launch
from jaxnav.data import dataset
from jaxnav.rollout import closed_loop
from jaxnav.training import checkpoint, history, loop

pytestmark = pytest.mark.slow

REPO = pathlib.Path(__file__).resolve().parents[1]
TIMEOUT_S = 420            # any wait on a job fails the test after this, never hangs
HEARTBEAT_S = 10           # a killed process is noticed after this (jax.distributed's heartbeat)
# The tests' tiny config as a config file; importing conftest also points the processes' JAX
# at this session's compile cache (JAXNAV_TEST_CACHE, passed on by `start`).
CONFIG_PY = f"""import sys
sys.path.insert(0, {str(REPO / 'tests')!r})
from conftest import tiny_config


def get_config():
  return tiny_config()
"""
JOB_FLAGS = [f"--heartbeat_timeout_s={HEARTBEAT_S}", "--sync_timeout_s=300"]
FLY_EPISODES = 6           # two batches of 3 worlds: one per process


def start(root: pathlib.Path, command: list[str], log: pathlib.Path,
          config: bool = True) -> subprocess.Popen:
  """`python -m jaxnav.launch --processes=2 -- COMMAND [--config=<tiny>]` in a subprocess
  (`fly` takes its config from the workdir)."""
  cfg_file = root / "tiny_config.py"
  cfg_file.write_text(CONFIG_PY)
  env = dict(os.environ, PYTHONPATH=str(REPO), JAXNAV_TEST_CACHE=jax.config.jax_compilation_cache_dir)
  args = [sys.executable, "-m", "jaxnav.launch", "--processes=2", f"--grace_s={3 * HEARTBEAT_S}",
          "--", command[0], *([f"--config={cfg_file}"] if config else []), *command[1:],
          *JOB_FLAGS]
  with open(log, "w") as f:
    return subprocess.Popen(args, cwd=root, env=env, stdout=f, stderr=subprocess.STDOUT)


def finish(proc: subprocess.Popen, log: pathlib.Path, status: int = 0) -> str:
  try:
    proc.wait(timeout=TIMEOUT_S)
  except subprocess.TimeoutExpired:
    proc.kill()
    proc.wait()
    pytest.fail(f"the job did not end within {TIMEOUT_S} s:\n" + log.read_text()[-4000:])
  out = log.read_text()
  assert (proc.returncode == 0) == (status == 0), out[-4000:]
  return out


def job_process(launcher: subprocess.Popen, index: int) -> int:
  """The pid of process `index` of the job the launcher started (from /proc)."""
  children = pathlib.Path(f"/proc/{launcher.pid}/task/{launcher.pid}/children").read_text().split()
  for pid in map(int, children):
    env = pathlib.Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    if f"JAX_PROCESS_ID={index}".encode() in env:
      return pid
  raise AssertionError(f"no process {index} among {children}")


def strip_timing(m: dict) -> dict:
  return {k: strip_timing(v) if isinstance(v, dict) else v for k, v in m.items()
          if not k.startswith("time/") and "per_s" not in k and "seconds" not in k}


def leaves(params) -> list[np.ndarray]:
  return [np.asarray(x) for x in jax.tree.leaves(params)]


@pytest.fixture(scope="module")
def train_job(tmp_path_factory, tiny_dataset):
  """`train` as a job of two processes on an empty workdir (it generates the dataset first),
  process 1 killed after the first checkpoint, then rerun to the end; and the same training
  in this one process."""
  root = tmp_path_factory.mktemp("job")
  wd = root / "train"
  latest = checkpoint.ckpt_dir(wd) / "latest"
  log = root / "killed.log"
  proc = start(root, ["train", f"--workdir={wd}"], log)
  deadline = time.monotonic() + TIMEOUT_S
  while not (latest.is_dir() and any((p / checkpoint.DIGESTS).is_file() for p in latest.iterdir())):
    if proc.poll() is not None or time.monotonic() > deadline:
      proc.kill()
      pytest.fail("the job ended before its first checkpoint:\n" + log.read_text()[-4000:])
    time.sleep(0.05)
  os.kill(job_process(proc, 1), signal.SIGKILL)
  killed = dict(log=finish(proc, log, status=1), status=proc.returncode,
                meta=checkpoint.load_meta(wd, "latest"))
  log = root / "resumed.log"
  resumed = finish(start(root, ["train", f"--workdir={wd}"], log), log)

  one = root / "one"
  one.mkdir()
  (one / "dataset").symlink_to(tiny_dataset, target_is_directory=True)
  ref = loop.train(tiny_config(), one, progress=False)
  return dict(root=root, wd=wd, one=one, ref=ref, killed=killed, resumed=resumed)


def test_two_processes_generate_the_single_process_dataset(train_job, tiny_dataset):
  got = train_job["wd"] / "dataset"
  names = sorted(p.name for p in got.iterdir() if p.is_file())
  assert dataset.MANIFEST in names and "overview.png" in names
  assert len([n for n in names if n.startswith("batch-")]) == 2      # one batch per process
  for name in names:
    assert (got / name).read_bytes() == (tiny_dataset / name).read_bytes(), name


def test_two_processes_train_like_one_within_float_tolerance(train_job):
  """The mean over the global batch is two partial sums all-reduced (gloo) instead of one
  sum: float32 rounding differs in the last bits, and Adam (which divides each gradient by
  its own running RMS) can turn that into up to ~learning_rate per step on parameters whose
  gradient is ~0. Against one process with two devices the job is bit for bit the same
  (experiments/results.md, "More than one process")."""
  wd, one = train_job["wd"], train_job["one"]
  job = [strip_timing(m) for m in history.read_metrics(wd / history.METRICS_FILE)]
  ref = [strip_timing(m) for m in history.read_metrics(one / history.METRICS_FILE)]
  assert [m["epoch"] for m in job] == [m["epoch"] for m in ref] == [1, 2]
  for a, b in zip(job, ref):
    assert a.keys() == b.keys() and a["step"] == b["step"]
    for k in a:
      if k.endswith("loss"):
        np.testing.assert_allclose(a[k], b[k], rtol=2e-4, err_msg=k)
      else:       # accuracies: a window's prediction may flip on such a difference
        np.testing.assert_allclose(a[k], b[k], atol=0.05, err_msg=k)
  info = [json.loads((d / loop.INFO_FILE).read_text()) for d in (wd, one)]
  assert info[0].pop("devices") == 2 and info[1].pop("devices") == 1 and info[0] == info[1]
  _, pa, _, _ = checkpoint.load_model(wd, "latest")
  _, pb, _, _ = checkpoint.load_model(one, "latest")
  lr, steps = tiny_config().train.learning_rate, checkpoint.load_meta(one, "latest")["step"]
  diff = np.concatenate([np.abs(a - b).ravel() for a, b in zip(leaves(pa), leaves(pb))])
  assert diff.max() <= 2 * lr * steps and np.quantile(diff, 0.99) < 1e-3, (diff.max(), steps)


def test_one_process_killed_stops_the_other_naming_it_and_the_rerun_resumes(train_job):
  killed, wd = train_job["killed"], train_job["wd"]
  log = killed["log"]
  assert killed["status"] == 128 + signal.SIGKILL                 # the launcher's status
  assert "launch: process 1 of 2 (pid" in log and "was killed by SIGKILL" in log, log[-3000:]
  # the other process stopped by itself (the launcher never had to end it), naming process 1:
  # jaxnav's watchdog, or jax.distributed's own fatal error when it gets there first
  assert "still running" not in log, log[-3000:]
  assert ("error: process 0 of 2: process 1 stopped sending heartbeats" in log
          or "stopped sending heartbeats):\n1" in log), log[-3000:]
  assert 0 < killed["meta"]["step"] < train_job["ref"]["step"]      # really killed mid-run
  assert f"resuming after epoch {killed['meta']['epoch']}" in train_job["resumed"]
  assert checkpoint.load_meta(wd, "latest")["step"] == train_job["ref"]["step"]
  assert [m["epoch"] for m in history.read_metrics(wd / history.METRICS_FILE)] == [1, 2]
  for which in checkpoint.WHICH:   # whole and verified; a save cut short was cleared
    folder = checkpoint.ckpt_dir(wd) / which
    assert all(p.name.isdigit() for p in folder.iterdir()), sorted(folder.iterdir())
    assert checkpoint.good_steps(wd, which) == sorted(
        (int(p.name) for p in folder.iterdir()), reverse=True)


def test_two_processes_fly_the_single_process_flights(train_job):
  """`fly` splits its batches of worlds over the processes and every process gathers the
  report: the job flies the episodes this one process flew to the same report. The rules' and
  the expert's flights of the one process are in the dataset's flight cache, so the job reads
  them as any later run would and flies the model (batches are dealt and gathered the same
  way for every pilot)."""
  wd, root = train_job["wd"], train_job["root"]
  shutil.rmtree(wd / "dataset" / "flights", ignore_errors=True)
  report = wd / "fly" / f"unseen-{FLY_EPISODES}ep.json"   # fewer than the 200 of a report
  closed_loop.fly(wd, "unseen", episodes=FLY_EPISODES, progress=False)
  ref = json.loads(report.read_text())
  cached = sorted((wd / "dataset" / "flights").iterdir())
  stamps = [p.stat().st_mtime_ns for p in cached]
  log = root / "fly.log"
  out = finish(start(root, ["fly", f"--workdir={wd}", "--split=unseen",
                            f"--episodes={FLY_EPISODES}", "--video=false"], log, config=False), log)
  assert "model" in out and "rules" in out and "expert" in out      # the table, by process 0
  job = json.loads(report.read_text())
  assert sorted((wd / "dataset" / "flights").iterdir()) == cached    # read, not flown again
  assert [p.stat().st_mtime_ns for p in cached] == stamps
  assert len(job["episode_ids"]) == FLY_EPISODES and job["rows"] == ref["rows"]
  for k in ("device", "date"):            # 'cpu x2': the job's devices; this process has one
    job.pop(k), ref.pop(k)
  assert strip_timing(job) == strip_timing(ref)


def test_a_job_of_one_process_starts_nothing(monkeypatch):
  for key in ("JAX_NUM_PROCESSES", "SLURM_STEP_NUM_TASKS"):
    monkeypatch.delenv(key, raising=False)
  assert distributed.planned_processes() == 1 and distributed.count() == 1
  assert not distributed.initialize()
  assert distributed.first("x", lambda: 7) == 7 and list(distributed.owned(5)) == [0, 1, 2, 3, 4]
  distributed.barrier("nothing to wait for")
  rows = {"a": np.arange(3)}
  assert distributed.gather(rows, "x") is rows
  monkeypatch.setenv("SLURM_STEP_NUM_TASKS", "4")
  assert distributed.planned_processes() == 4
  monkeypatch.setenv("JAX_NUM_PROCESSES", "two")
  with pytest.raises(distributed.DistributedError, match="JAX_NUM_PROCESSES='two'"):
    distributed.planned_processes()
  env = launch.job_env(1, 2, 1234, env={})
  assert env == dict(JAX_COORDINATOR_ADDRESS="127.0.0.1:1234", JAX_NUM_PROCESSES="2",
                     JAX_PROCESS_ID="1")
