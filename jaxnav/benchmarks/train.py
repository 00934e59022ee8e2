"""Training throughput: sequences/s of the jitted Adam step with the split held on the device.

  python -m jaxnav.benchmark train --config=configs/paper.py --batch 32 256

The split is synthetic (random depth, labels and victim vectors of the config's shapes, as
many frames as --frames), so it measures the step, not the data. The step is the one
`jaxnav.train` runs: window gather on the device, forward, backward, Adam. Reports the
steady-state step time and, for the config's own batch size, the projected time of
train.epochs epochs over --frames frames (evaluation excluded).
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import config as jconfig
from jaxnav import models
from jaxnav.benchmarks import device_name, print_table, write_results
from jaxnav.training import state as tstate


def add_arguments(p):
  p.add_argument("--config", default="configs/paper.py")
  p.add_argument("--batch", type=int, nargs="+", default=[32, 256])
  p.add_argument("--dtype", nargs="+", default=None,
                 help="model.dtype values to time (default: the config's)")
  p.add_argument("--frames", type=int, default=4485, help="synthetic split size (paper: 4,485)")
  p.add_argument("--steps", type=int, default=50, help="timed steps per point")
  p.add_argument("--out", default="runs/benchmarks")


def synthetic_split(cfg, frames: int, seed: int = 0) -> dict[str, jax.Array]:
  rng = np.random.default_rng(seed)
  h, w = cfg.camera.height, cfg.camera.width
  return dict(depth_mm=jax.device_put(rng.integers(0, 12000, (frames, h, w), dtype=np.uint16)),
              victim=jax.device_put(rng.normal(size=(frames, 4)).astype(np.float32)),
              prev_action=jax.device_put(
                  rng.integers(-1, cfg.model.num_actions, frames).astype(np.int32)),
              odometry=jax.device_put(rng.normal(size=(frames, models.ODOMETRY_DIM)).astype(np.float32)),
              label=jax.device_put(rng.integers(0, cfg.model.num_actions, frames).astype(np.int32)))


def time_step(cfg, data, batch: int, steps: int) -> dict:
  t = cfg.train
  model = models.build_model(cfg.model)
  tx = tstate.make_optimizer(t.learning_rate)
  state = tstate.create_train_state(model, tx, t.seq_len, cfg.camera.height, cfg.camera.width,
                                    t.seed)
  step = tstate.make_train_step(model, tx, cfg.camera.max_range_m, t.seq_len)
  n = data["label"].shape[0]
  rng = np.random.default_rng(1)
  idx = [jnp.asarray(rng.integers(t.seq_len - 1, n, batch).astype(np.int32))
         for _ in range(steps)]
  t0 = time.perf_counter()
  state, out = step(state, data, idx[0])
  jax.block_until_ready(out)
  compile_s = time.perf_counter() - t0
  for i in range(3):
    state, out = step(state, data, idx[i])
  jax.block_until_ready(out)
  t0 = time.perf_counter()
  for i in range(steps):
    state, out = step(state, data, idx[i])
  jax.block_until_ready((state.params, out))
  dt = (time.perf_counter() - t0) / steps
  return dict(backbone=cfg.model.backbone, dtype=cfg.model.dtype, seq_len=t.seq_len, batch=batch,
              step_ms=round(dt * 1e3, 3), sequences_per_s=round(batch / dt),
              compile_s=round(compile_s, 1))


def run(args):
  base = jconfig.load_config_file(args.config)
  data = synthetic_split(base, args.frames)
  windows = args.frames - base.train.seq_len + 1
  rows = []
  for dtype in args.dtype or [base.model.dtype]:
    for batch in args.batch:
      cfg = jconfig.load_config_file(args.config)
      cfg.model.dtype = dtype
      jconfig.validate(cfg)
      row = time_step(cfg, data, batch, args.steps)
      steps_per_epoch = windows // batch
      row["epochs_s"] = round(cfg.train.epochs * steps_per_epoch * row["step_ms"] / 1e3, 1)
      rows.append(row)
  print(f"device: {device_name()}; {args.config}, {args.frames} frames, "
        f"epochs_s = {base.train.epochs} epochs of {windows} windows (no evaluation)")
  print_table(rows)
  print("results:", write_results(args.out, "train", rows, dict(config=args.config,
                                                                 frames=args.frames)))
