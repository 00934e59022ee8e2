"""Training throughput: sequences/s of the jitted Adam step with the split held on the device.

  python -m jaxnav.benchmark train --config=configs/paper.py --batch=32,256
  python -m jaxnav.benchmark train --config=configs/gpu.py --batch=256,1024 --devices=1,2,4,8

The split is synthetic (random depth, labels and victim vectors of the config's shapes, as
many frames as --frames), so it measures the step, not the data. The step is the one
`jaxnav.train` runs: window gather on the device, forward, backward, Adam and, where the
config keeps one (`train.average_decay`), the parameters' moving average; its loss is the
config's (the synthetic frames hold random expert scores for `train.cost_weight` and
`train.score_temperature`, and the ring's clearance for a camera with one). Reports the
steady-state step time and, for the config's own batch size, the projected time of
train.epochs epochs over --frames frames (evaluation excluded).

With several devices it also times the data-parallel step (`jaxnav.training.parallel`) on
the first n of them for each n of --devices (default 1, 2, 4, ... and all): --batch is the
global batch, split over the n devices, and `speedup` is sequences/s over one device's.

`--data host` times the path of a split too large for the device (`train.device_data_max_mb`):
the same frames written as a shard, memory-mapped, each batch gathered on the host and put
on the device, `--prefetch` batches ahead of the step (0: the step waits for each gather).

  python -m jaxnav.benchmark train --config=configs/paper.py --batch=256 --data=device,host

`--processes=1,2` times the step in jobs of that many processes on this machine (each n > 1
started by `jaxnav.launch`, one CPU device per process, the all-reduce through gloo;
`jaxnav.distributed`): --batch is the global batch, split over all their devices, and each
row gives the job's steps/s.

  python -m jaxnav.benchmark train --config=configs/default.py --batch=32 --processes=1,2
"""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys
import tempfile
import time

import jax
import ml_collections
import numpy as np
from absl import flags

from jaxnav import cli, distributed, models
from jaxnav import config as jconfig
from jaxnav.data import dataset, shards
from jaxnav.errors import ConfigError
from jaxnav.reporting import device_name, print_table, write_results
from jaxnav.sim import config as sim_config
from jaxnav.training import parallel, splits, windows
from jaxnav.training import state as tstate
from jaxnav.training import step as step_

_CONFIG = cli.define_config("configs/paper.py")
_BATCH = cli.define_numbers("batch", [32, 256], "Global batch sizes.")
_DTYPE = flags.DEFINE_list("dtype", None, "model.dtype values to time (default: the config's).")
_FRAMES = flags.DEFINE_integer("frames", 4485, "Synthetic split size (paper: 4,485).", lower_bound=2)
_STEPS = flags.DEFINE_integer("steps", 50, "Timed steps per point.", lower_bound=1)
_DEVICES = cli.define_numbers("devices", None, "Device counts to time, each on the first n devices "
                              "(default: 1, 2, 4, ... and all of them; just 1 on one device).")
_DATA = flags.DEFINE_multi_enum("data", ["device"], ["device", "host"], "Where the split lives: on "
                                "the device (gathered in the step) or in a memory-mapped shard "
                                "(gathered on the host); repeat the flag for both.")
_PREFETCH = cli.define_numbers("prefetch", [0, 4], "With --data=host: batches gathered ahead "
                               "of the step (train.prefetch_batches).")
_PROCESSES = cli.define_numbers("processes", None, "Process counts to time, each as a job of "
                                "that many processes on this machine (one CPU device each).")
_OUT = flags.DEFINE_string("out", "runs/benchmarks", "Output folder.")


def trained_config(cfg) -> ml_collections.ConfigDict:
  """The config as `jaxnav.train` trains it on a dataset of its own: the model's fields that
  a dataset fixes (`splits.with_dataset`: its actions, its depth range, the ring it reads),
  from the config's actions and camera."""
  return splits.with_dataset(cfg, dict(action_names=sim_config.action_names(cfg.sim),
                                       camera=cfg.camera.to_dict()))


def device_counts(available: int) -> list[int]:
  """1, 2, 4, ... below the number of devices, and that number."""
  counts = [1]
  while counts[-1] * 2 < available:
    counts.append(counts[-1] * 2)
  return counts + [available] if available > 1 else counts


def synthetic_frames(cfg, frames: int, seed: int = 0) -> dict[str, np.ndarray]:
  """Random frames of the config's shapes, on the host (`parallel.replicate` puts them on
  the devices): the expert's scores of every action, and the ring's clearance where the
  model reads one (`model.ring` headings), and the bird head's targets where it has one."""
  rng = np.random.default_rng(seed)
  h, w, k = cfg.camera.height, cfg.camera.width, cfg.model.num_actions
  host = dict(depth_mm=rng.integers(0, 12000, (frames, h, w), dtype=np.uint16),
              victim=rng.normal(size=(frames, 4)).astype(np.float32),
              prev_action=rng.integers(-1, k, frames).astype(np.int32),
              odometry=rng.normal(size=(frames, models.ODOMETRY_DIM)).astype(np.float32),
              label=rng.integers(0, k, frames).astype(np.int32),
              scores=rng.normal(size=(frames, k)).astype(np.float32))
  if cfg.model.ring:
    host["clearance"] = rng.uniform(0.2, cfg.camera.ring_range_m,
                                    (frames, cfg.model.ring)).astype(np.float32)
  if cfg.model.bird_headings:   # the bird head's targets
    host["bird_nearness"] = rng.uniform(0.0, 1.0, (frames, cfg.model.bird_headings)).astype(np.float32)
  return host


def mapped_split(host: dict[str, np.ndarray], seq_len: int, folder) -> windows.Split:
  """The synthetic frames as a split a run too large for the device has: written as one
  shard in folder, depth left in the file (memory-mapped), gathered on the host."""
  n = host["label"].shape[0]
  frames = dict(host, executed=np.maximum(host["prev_action"], 0), episode=np.zeros(n, np.int32),
                step=np.arange(n, dtype=np.int32), quat=np.tile(np.float32([1, 0, 0, 0]), (n, 1)),
                vel=host["odometry"][:, :3], ang_vel=host["odometry"][:, 3:])
  path = pathlib.Path(folder) / "synthetic.npz"
  shards.write_npz(path, frames, own=True)     # every process of a job its own
  return windows.Split(dataset.map_shard(path), seq_len, on_device=False,
                       clearance=host.get("clearance"), birds=host.get("bird_nearness"))


def time_step(cfg, data, batch: int, steps: int, mesh=None, prefetch: int | None = None) -> dict:
  """One row: the step's time at this global batch, data-parallel over mesh if given.

  data: the split on the device (a dict of arrays), or a `windows.Split` on the host whose
  batches are gathered `prefetch` ahead.
  """
  t = cfg.train
  model = models.build_model(cfg.model)
  tx = tstate.make_optimizer(t.learning_rate, average_decay=t.average_decay)
  state = tstate.create_train_state(model, tx, t.seq_len, cfg.camera.height, cfg.camera.width,
                                    t.seed)
  host = isinstance(data, windows.Split)
  frame_labels = np.asarray(data.labels if host else data["label"])
  n = frame_labels.shape[0]   # frames
  hp = step_.StepConfig.of(t, frame_labels, sim_config.action_names(cfg.sim),
                           sim_config.action_table(cfg.sim), cfg.sensor, cfg.camera.max_range_m)
  step = step_.make_train_step(model, tx, hp, mesh=mesh, indexed=not host)
  rng = np.random.default_rng(1)
  state = parallel.replicate(state, mesh)
  ends = rng.integers(t.seq_len - 1, n, (steps, batch)).astype(np.int32)
  if host:
    args = lambda rows: data.iter_batch_args(rows, mesh, prefetch)
  else:
    idx = [(data, parallel.shard_batch(e, mesh)) for e in ends]
    args = lambda rows: idx[:len(rows)]
  t0 = time.perf_counter()
  for a in args(ends[:1]):
    state, out = step(state, *a)
  jax.block_until_ready(out)
  compile_s = time.perf_counter() - t0
  for a in args(ends[:3]):
    state, out = step(state, *a)
  jax.block_until_ready(out)
  t0 = time.perf_counter()
  for a in args(ends):
    state, out = step(state, *a)
  jax.block_until_ready((state.params, out))
  dt = (time.perf_counter() - t0) / steps
  return dict(backbone=cfg.model.backbone, dtype=cfg.model.dtype, seq_len=t.seq_len, batch=batch,
              data="device" if not host else f"host, prefetch {prefetch}",
              step_ms=round(dt * 1e3, 3), sequences_per_s=round(batch / dt),
              compile_s=round(compile_s, 1))


def run():
  if _PROCESSES.value:
    return run_processes(_PROCESSES.value)
  base = trained_config(cli.config_value(_CONFIG))
  available = jax.device_count()
  counts = _DEVICES.value or device_counts(available)
  batches = _BATCH.value
  prefetches = _PREFETCH.value
  frames, data_at = _FRAMES.value, set(_DATA.value)
  if max(counts) > available or min(counts) < 1:
    raise ConfigError(f"--devices={_DEVICES.value}: this machine has {available} device(s)")
  bad = [f"--batch={b} on {n} devices" for b in batches for n in counts if b % n]
  if bad:
    raise ConfigError(f"each global batch must split evenly over the devices: {', '.join(bad)}")
  if min(prefetches) < 0:
    raise ConfigError(f"--prefetch={_PREFETCH.value}: batches ahead must be >= 0")
  meshes = {n: parallel.data_mesh(devices=jax.devices()[:n]) for n in counts}
  host = synthetic_frames(base, frames)
  on_device = {n: parallel.replicate(host, meshes[n]) for n in counts} if "device" in data_at else {}
  folder = tempfile.TemporaryDirectory(prefix="jaxnav-bench-")
  split = mapped_split(host, base.train.seq_len, folder.name) if "host" in data_at else None
  placements = ([(None, None)] if "device" in data_at else []) + (
      [(split, k) for k in prefetches] if split is not None else [])
  num_windows = frames - base.train.seq_len + 1
  rows = []
  for dtype in _DTYPE.value or [base.model.dtype]:
    for batch in batches:
      cfg = ml_collections.ConfigDict(base.to_dict())
      cfg.model.dtype = dtype
      jconfig.validate(cfg)
      for n in counts:
        for data, prefetch in placements:
          row = time_step(cfg, on_device[n] if data is None else data, batch, _STEPS.value,
                          meshes[n], prefetch)
          if counts != [1]:   # one device: the table as it always was
            one = row if n == 1 else next((r for r in rows if r["devices"] == 1 and r["batch"] == batch
                                           and r["dtype"] == dtype and r["data"] == row["data"]), None)
            row = {**{k: row[k] for k in ("backbone", "dtype", "seq_len", "batch")}, "devices": n,
                   **row}
            row["speedup"] = round(row["sequences_per_s"] / one["sequences_per_s"], 2) if one else None
          steps_per_epoch = num_windows // batch
          row["epochs_s"] = round(cfg.train.epochs * steps_per_epoch * row["step_ms"] / 1e3, 1)
          rows.append(row)
  folder.cleanup()
  print(f"device: {device_name()}; {cli.config_file()}, {frames} frames, "
        f"epochs_s = {base.train.epochs} epochs of {num_windows} windows (no evaluation)")
  print_table(rows)
  print("results:", write_results(_OUT.value, "train", rows, dict(config=cli.config_file(),
                                                                   frames=frames)))


# ------------------------------------------------------------------ jobs of several processes


def _job_rows(cfg, batches: list[int]) -> list[dict]:
  """The step timed on every device of this job (one process: its first device only)."""
  devices = jax.devices() if distributed.count() > 1 else jax.devices()[:1]
  mesh = parallel.data_mesh(devices=devices)
  bad = [b for b in batches if b % len(devices)]
  if bad:
    raise ConfigError(f"--batch={','.join(map(str, bad))}: a global batch must split evenly "
                      f"over the {len(devices)} devices of {distributed.count()} processes")
  data = parallel.replicate(synthetic_frames(cfg, _FRAMES.value), mesh)
  rows = []
  for batch in batches:
    row = time_step(cfg, data, batch, _STEPS.value, mesh)
    rows.append({"processes": distributed.count(), "devices": len(devices),
                 **{k: row[k] for k in ("backbone", "dtype", "seq_len", "batch", "step_ms")},
                 "steps_per_s": round(1e3 / row["step_ms"], 2),
                 "sequences_per_s": row["sequences_per_s"], "compile_s": row["compile_s"]})
  return rows


def _passed_on() -> list[str]:
  """This command's flags but --processes and --out, for the jobs it starts."""
  out, skip = [], False
  for arg in sys.argv[2:]:
    if skip:
      skip = False
    elif arg in ("--processes", "--out"):
      skip = True
    elif not arg.startswith(("--processes=", "--out=")):
      out.append(arg)
  return out


def _launched(n: int) -> list[dict]:
  """The rows of a job of n processes on this machine (`jaxnav.launch`)."""
  with tempfile.TemporaryDirectory(prefix="jaxnav-bench-") as out:
    cmd = [sys.executable, "-m", "jaxnav.launch", f"--processes={n}", "--", "benchmark", "train",
           *_passed_on(), f"--processes={n}", f"--out={out}"]
    r = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if r.returncode:
      raise RuntimeError(f"the job of {n} processes failed (status {r.returncode}):\n"
                         + r.stderr[-3000:])
    return json.loads((pathlib.Path(out) / "train.json").read_text())["rows"]


def run_processes(counts: list[int]) -> None:
  """--processes: in one process, each count timed (n > 1 as a job it starts); in a job, the
  job itself (its count the only one asked for)."""
  cfg = trained_config(cli.config_value(_CONFIG))
  batches = _BATCH.value
  if min(counts) < 1:
    raise ConfigError(f"--processes={_PROCESSES.value}: counts must be >= 1")
  if distributed.count() > 1:
    if counts != [distributed.count()]:
      raise ConfigError(f"--processes={_PROCESSES.value} in a job of {distributed.count()} "
                        "processes: start `python -m jaxnav.benchmark train --processes=...` in "
                        "one process, it starts the jobs")
    rows = _job_rows(cfg, batches)
  else:
    rows = [r for n in counts for r in (_job_rows(cfg, batches) if n == 1 else _launched(n))]
  for r in rows:
    one = next((o for o in rows if o["processes"] == 1 and o["batch"] == r["batch"]), None)
    r["speedup"] = round(r["steps_per_s"] / one["steps_per_s"], 2) if one else None
  print(f"device: {device_name()}; {cli.config_file()}, {_FRAMES.value} frames, "
        f"{_STEPS.value} timed steps per row; steps/s of the job, global batch --batch")
  print_table(rows)
  print("results:", write_results(_OUT.value, "train", rows, dict(config=cli.config_file(),
                                                                   frames=_FRAMES.value)))
