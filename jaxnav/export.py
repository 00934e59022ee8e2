"""Serialises a trained model with `jax.export` for runtimes that need only jax + numpy.

  python -m jaxnav.export --workdir=runs/default --out=exported/ [--which=best]

Writes to the --out folder (params are baked in as constants, batch 1, float32):
  stream_step.jaxexport  (buffer (1,T,h,w,C), victims (1,T,4), count (1,) int32,
                          frame (1,H,W,1) in [0,1], victim (1,4) m, prev_action (1,) int32,
                          odometry (1,6)) -> (buffer, victims, count, logits (1,K))
  window.jaxexport       (depth (1,T,H,W,1) in [0,1], victims (1,T,4) m (one per frame),
                          prev_action (1,) int32, odometry (1,6)) -> logits (1,K)
  (prev_action: the action flown since the previous frame, -1 when unknown; odometry: the
  drone's velocity m/s and angular velocity rad/s in the heading frame, ignored by a model
  trained without it: export.json says which)
  export.json            format (2), shapes, dtypes, action names, max_range_m for
                          normalising depth
Use: `exp = jax.export.deserialize(open(f, 'rb').read()); exp.call(*args)`; start the stream
with zero buffers and count 0 (the first frame fills the window, see jaxnav.infer.streaming).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import jax
import jax.numpy as jnp

from jaxnav import models
from jaxnav.data.shards import atomic_write, write_json
from jaxnav.infer import streaming
from jaxnav.training import checkpoint

STREAM_FILE = "stream_step.jaxexport"
WINDOW_FILE = "window.jaxexport"
META_FILE = "export.json"
# 2: the stream step carries the window's victim vectors (format 1, before it: no `victims`)
EXPORT_FORMAT = 2


class ExportError(RuntimeError):
  """A missing or unreadable export folder."""


def export_model(model, params, seq_len: int, height: int, width: int):
  """(stream Exported, window Exported, meta dict) for batch 1."""
  step = streaming.make_step(model, "stream")
  state = streaming.init_state(model, params, "stream", seq_len, height, width, batch=1)

  def stream_fn(buffer, victims, count, frame, victim, prev_action, odometry):
    s, logits = step(params, streaming.StreamState(buffer=buffer, victims=victims, count=count),
                     frame, victim, prev_action, odometry)
    return s.buffer, s.victims, s.count, logits

  def window_fn(depth, victims, prev_action, odometry):
    return model.apply({"params": params}, depth, victims, prev_action, odometry)

  f32 = jnp.float32
  frame = jax.ShapeDtypeStruct((1, height, width, 1), f32)
  victim = jax.ShapeDtypeStruct((1, 4), f32)
  buf = jax.ShapeDtypeStruct(state.buffer.shape, state.buffer.dtype)
  victims = jax.ShapeDtypeStruct((1, seq_len, 4), f32)
  cnt = jax.ShapeDtypeStruct((1,), jnp.int32)
  prev = jax.ShapeDtypeStruct((1,), jnp.int32)
  odo = jax.ShapeDtypeStruct((1, models.ODOMETRY_DIM), f32)
  window = jax.ShapeDtypeStruct((1, seq_len, height, width, 1), f32)
  ex_stream = jax.export.export(jax.jit(stream_fn))(buf, victims, cnt, frame, victim, prev, odo)
  ex_window = jax.export.export(jax.jit(window_fn))(window, victims, prev, odo)
  meta = dict(format=EXPORT_FORMAT, seq_len=seq_len, height=height, width=width,
              stream_inputs=dict(buffer=list(buf.shape), victims=list(victims.shape), count=[1],
                                 frame=list(frame.shape), victim=[1, 4], prev_action=[1],
                                 odometry=list(odo.shape)),
              window_inputs=dict(depth=list(window.shape), victims=list(victims.shape),
                                 prev_action=[1], odometry=list(odo.shape)),
              victims="the victim vector (dx, dy, dz, distance) m, heading frame, of each frame",
              uses_victim_change=bool(model.victim_change),
              prev_action="int32 action id flown since the previous frame, -1 when unknown",
              odometry="velocity (m/s) and angular velocity (rad/s) in the heading frame",
              uses_odometry=bool(model.odometry_embed_dim),
              buffer_dtype=str(state.buffer.dtype), platforms=list(ex_stream.platforms))
  return ex_stream, ex_window, meta


def export_workdir(workdir, out, which: str = "best") -> pathlib.Path:
  model, params, cfg, names = checkpoint.load_model(workdir, which)
  ex_s, ex_w, meta = export_model(model, params, cfg.train.seq_len, cfg.camera.height,
                                  cfg.camera.width)
  meta.update(action_names=list(names), max_range_m=float(cfg.camera.max_range_m),
              depth_input="normalize_depth(mm): mm / (1000 * max_range_m), 0 (no return) -> 1, "
                          "clipped to [0, 1]")
  out = pathlib.Path(out)
  out.mkdir(parents=True, exist_ok=True)
  atomic_write(out / STREAM_FILE, bytes(ex_s.serialize()))
  atomic_write(out / WINDOW_FILE, bytes(ex_w.serialize()))
  write_json(out / META_FILE, meta, sort_keys=False)
  return out


def load_exported(folder):
  """(stream Exported, window Exported, meta) from an export folder; ExportError if unusable."""
  folder = pathlib.Path(folder)
  out = []
  for name in (STREAM_FILE, WINDOW_FILE):
    path = folder / name
    if not path.is_file():
      raise ExportError(f"'{path}' missing: export with `python -m jaxnav.export "
                        f"--workdir=DIR --out={folder}`")
    try:
      out.append(jax.export.deserialize(bytearray(path.read_bytes())))
    except Exception as e:  # noqa: BLE001 - flatbuffer/MLIR errors vary
      raise ExportError(f"'{path}' is not a valid jax.export file ({type(e).__name__}: {e})") from e
  try:
    meta = json.loads((folder / META_FILE).read_text())
  except (OSError, ValueError) as e:
    raise ExportError(f"'{folder / META_FILE}' missing or not JSON ({e})") from e
  return out[0], out[1], meta


def main(argv=None):
  p = argparse.ArgumentParser(prog="python -m jaxnav.export", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--workdir", required=True)
  p.add_argument("--out", required=True, help="output folder")
  p.add_argument("--which", default="best", choices=checkpoint.WHICH)
  a = p.parse_args(argv)
  try:
    out = export_workdir(a.workdir, a.out, a.which)
  except checkpoint.CheckpointError as e:
    sys.exit(f"error: {e}")
  print(f"wrote {out / STREAM_FILE}, {out / WINDOW_FILE}, {out / META_FILE}")


if __name__ == "__main__":
  main()
