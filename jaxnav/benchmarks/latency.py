"""Per-frame inference latency: streaming step (cached features) vs the paper's T-frame window.

  python -m jaxnav.benchmark latency --workdir=runs/default
  python -m jaxnav.benchmark latency --config=configs/default.py   # random init, no workdir

Batch 1: median/p90/p99/max over --frames frames after warm-up, each frame synchronised with
block_until_ready, with the parameters compiled in (as `jaxnav.export` does) and passed as
arguments. Then throughput (frames/s) for batches 1, 4, .., 1024. Compile time apart.
Writes latency.json and latency.png (the seed paper's Fig. 10 with 30 / 60 FPS budgets).
"""

from __future__ import annotations

import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import config as jconfig
from jaxnav import models
from jaxnav import benchmarks
from jaxnav.infer import streaming
from jaxnav.training import checkpoint
from jaxnav.training import state as tstate

BUDGETS_MS = {"30 FPS": 1000 / 30, "60 FPS": 1000 / 60}


def add_arguments(parser):
  parser.add_argument("--workdir", default=None, help="trained run (else --config, random init)")
  parser.add_argument("--config", default="configs/default.py")
  parser.add_argument("--frames", type=int, default=1000, help="timed frames per mode, batch 1")
  parser.add_argument("--warmup", type=int, default=20)
  parser.add_argument("--batches", default="1,4,16,64,256,1024")
  parser.add_argument("--min_seconds", type=float, default=1.0, help="per throughput point")
  parser.add_argument("--out", default="results/benchmarks")


def _model(args):
  if args.workdir:
    model, params, cfg, _ = checkpoint.load_model(args.workdir)
    return model, params, cfg, f"workdir {args.workdir}"
  cfg = jconfig.load_config_file(args.config)
  model = models.build_model(cfg.model)
  params = tstate.init_params(model, cfg.train.seq_len, cfg.camera.height, cfg.camera.width, 0)
  return model, params, cfg, f"config {args.config} (random init)"


PARAMS = ("baked", "arg")   # params compiled in as constants (as exported) / passed per call


def _setup(model, params, mode, t, h, w, batch, how="baked"):
  """(call(state) -> (state, logits), state, compile seconds) of one jitted streaming step."""
  raw = streaming.make_step(model, mode)
  frame = jax.random.uniform(jax.random.key(1), (batch, h, w, 1))
  victim = jnp.tile(jnp.array([[3.0, 1.0, 0.5, 3.2]]), (batch, 1))
  prev = jnp.ones((batch,), jnp.int32)             # the action flown since the last frame
  if how == "baked":   # fewer arguments to flatten and transfer per call
    step = jax.jit(lambda s, f, v, a: raw(params, s, f, v, a), donate_argnums=0)
    call = lambda s: step(s, frame, victim, prev)
  else:
    step = jax.jit(raw, donate_argnums=1)
    call = lambda s: step(params, s, frame, victim, prev)
  state = streaming.init_state(model, params, mode, t, h, w, batch=batch)
  t0 = time.perf_counter()
  state, logits = call(state)
  jax.block_until_ready(logits)
  return call, state, time.perf_counter() - t0


def per_frame_ms(model, params, mode, t, h, w, frames, warmup, how="baked"):
  call, state, compile_s = _setup(model, params, mode, t, h, w, 1, how)
  for _ in range(warmup):
    state, logits = call(state)
  jax.block_until_ready(logits)
  ms = np.empty(frames)
  for i in range(frames):
    t0 = time.perf_counter()
    state, logits = call(state)
    logits.block_until_ready()
    ms[i] = (time.perf_counter() - t0) * 1e3
  return ms, compile_s


def throughput(model, params, mode, t, h, w, batch, min_seconds):
  call, state, compile_s = _setup(model, params, mode, t, h, w, batch)
  state, logits = call(state)
  jax.block_until_ready(logits)
  n, t0 = 0, time.perf_counter()
  while n < 3 or time.perf_counter() - t0 < min_seconds:
    state, logits = call(state)
    jax.block_until_ready(logits)
    n += 1
  dt = (time.perf_counter() - t0) / n
  return dict(mode=mode, batch=batch, step_ms=round(dt * 1e3, 3),
              frames_per_s=round(batch / dt, 1), compile_s=round(compile_s, 2))


def run(args):
  model, params, cfg, source = _model(args)
  t, h, w = cfg.train.seq_len, cfg.camera.height, cfg.camera.width
  print(f"{source}: {cfg.model.backbone} x{cfg.model.width}, T={t}, {h}x{w}, "
        f"{models.count_params(params):,} params on {benchmarks.device_name()}")
  rows, samples = [], {}
  for mode in streaming.MODES:
    for how in PARAMS:
      ms, compile_s = per_frame_ms(model, params, mode, t, h, w, args.frames, args.warmup, how)
      if how == "baked":
        samples[mode] = ms
      rows.append(dict(mode=mode, params=how, batch=1, frames=args.frames,
                       median_ms=round(float(np.median(ms)), 3),
                       p90_ms=round(float(np.percentile(ms, 90)), 3),
                       p99_ms=round(float(np.percentile(ms, 99)), 3),
                       max_ms=round(float(ms.max()), 3), compile_s=round(compile_s, 2)))
  benchmarks.print_table(rows)
  tput = [throughput(model, params, mode, t, h, w, int(b), args.min_seconds)
          for mode in streaming.MODES for b in args.batches.split(",")]
  benchmarks.print_table(tput)
  path = benchmarks.write_results(args.out, "latency", rows, dict(
      source=source, seq_len=t, height=h, width=w, backbone=cfg.model.backbone,
      throughput=tput, budgets_ms=BUDGETS_MS))
  png = _plot(samples, tput, pathlib.Path(args.out) / "latency.png", t)
  print(f"wrote {path} and {png}")


def _plot(samples, tput, path, t):
  from jaxnav.training.plots import plt, save_figure  # pylint: disable=import-outside-toplevel
  fig, (a0, a1) = plt.subplots(1, 2, figsize=(11, 4))
  for mode, ms in samples.items():
    a0.plot(np.arange(len(ms)), ms, lw=0.6, label=f"{mode} (median {np.median(ms):.2f} ms)")
  for (name, v), ls in zip(BUDGETS_MS.items(), ("--", ":")):
    for ax in (a0, a1):
      ax.axhline(v, color="k", ls=ls, lw=1, label=f"{v:.2f} ms ({name})")
  a0.set_xlabel("frame")
  a0.set_ylabel("latency per frame (ms), batch 1")
  a0.set_yscale("log")
  a0.set_title(f"Per-frame inference latency, T = {t}")
  a0.legend(fontsize=8)
  for mode in streaming.MODES:
    r = [x for x in tput if x["mode"] == mode]
    a1.plot([x["batch"] for x in r], [x["step_ms"] / x["batch"] for x in r], "o-", label=mode)
  a1.set_xscale("log", base=4)
  a1.set_yscale("log")
  a1.set_xlabel("streams per step (batch)")
  a1.set_ylabel("ms per frame (step time / batch)")
  a1.set_title("Batched streams")
  a1.legend(fontsize=8)
  fig.tight_layout()
  save_figure(fig, path, dpi=120, tight=False)
  return path
