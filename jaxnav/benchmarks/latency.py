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

from absl import flags

from jaxnav import cli, models
from jaxnav.figures import plt, save_figure
from jaxnav.models import streaming
from jaxnav.reporting import device_name, print_table, write_results
from jaxnav.training import checkpoint
from jaxnav.training import state as tstate

BUDGETS_MS = {"30 FPS": 1000 / 30, "60 FPS": 1000 / 60}

_CONFIG = cli.define_config("configs/default.py")
_WORKDIR = flags.DEFINE_string("workdir", None, "A trained run (else --config, random init).")
_FRAMES = flags.DEFINE_integer("frames", 1000, "Timed frames per mode, batch 1.", lower_bound=1)
_WARMUP = flags.DEFINE_integer("warmup", 20, "Untimed frames first.", lower_bound=0)
_BATCHES = cli.define_numbers("batches", [1, 4, 16, 64, 256, 1024],
                              "Streams per step for the throughput points.")
_MIN_SECONDS = flags.DEFINE_float("min_seconds", 1.0, "Per throughput point.", lower_bound=0)
_OUT = flags.DEFINE_string("out", "runs/benchmarks", "Output folder.")


def _model():
  if _WORKDIR.value:
    model, params, cfg, _ = checkpoint.load_model(_WORKDIR.value)
    return model, params, cfg, f"workdir {_WORKDIR.value}"
  cfg = cli.config_value(_CONFIG)
  model = models.build_model(cfg.model)
  params = tstate.init_params(model, cfg.train.seq_len, cfg.camera.height, cfg.camera.width, 0)
  return model, params, cfg, f"config {cli.config_file()} (random init)"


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


def run():
  model, params, cfg, source = _model()
  t, h, w = cfg.train.seq_len, cfg.camera.height, cfg.camera.width
  print(f"{source}: {cfg.model.backbone} x{cfg.model.width}, T={t}, {h}x{w}, "
        f"{models.count_params(params):,} params on {device_name()}")
  rows, samples = [], {}
  for mode in streaming.MODES:
    for how in PARAMS:
      ms, compile_s = per_frame_ms(model, params, mode, t, h, w, _FRAMES.value, _WARMUP.value, how)
      if how == "baked":
        samples[mode] = ms
      rows.append(dict(mode=mode, params=how, batch=1, frames=_FRAMES.value,
                       median_ms=round(float(np.median(ms)), 3),
                       p90_ms=round(float(np.percentile(ms, 90)), 3),
                       p99_ms=round(float(np.percentile(ms, 99)), 3),
                       max_ms=round(float(ms.max()), 3), compile_s=round(compile_s, 2)))
  print_table(rows)
  tput = [throughput(model, params, mode, t, h, w, b, _MIN_SECONDS.value)
          for mode in streaming.MODES for b in _BATCHES.value]
  print_table(tput)
  path = write_results(_OUT.value, "latency", rows, dict(
      source=source, seq_len=t, height=h, width=w, backbone=cfg.model.backbone,
      throughput=tput, budgets_ms=BUDGETS_MS))
  png = _plot(samples, tput, pathlib.Path(_OUT.value) / "latency.png", t)
  print(f"wrote {path} and {png}")


def _plot(samples, tput, path, t):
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
