"""A trained model serialised with `jax.export`, for runtimes that need only jax, numpy and flatbuffers."""

from __future__ import annotations

import dataclasses
import json
import pathlib

import jax
import jax.numpy as jnp

from jaxnav import models
from jaxnav.errors import ExportError
from jaxnav.files import atomic_write, write_json
from jaxnav.models import streaming
from jaxnav.training import checkpoint


STREAM_FILE = "stream_step.jaxexport"
WINDOW_FILE = "window.jaxexport"
META_FILE = "export.json"
# 3: raw depth in millimetres in, the model's input contract inside; lowered for CPU and CUDA
EXPORT_FORMAT = 3
PLATFORMS = ("cpu", "cuda")


def contract(model) -> dict:
  """What each input of the exported functions means, from the model's own spec."""
  s = model.spec
  return dict(
      depth_mm=("float32 z-depth in millimetres (distance along the optical axis; 0 = no "
                f"return): divided by {1000 * s.depth_max_m:g} (depth_max_m {s.depth_max_m:g} m) "
                "and clipped to [0, 1], no return read as 1"),
      victim=("the victim vector (dx, dy, dz, distance) in metres in the heading frame (x "
              f"forward, y left, z up; yaw only), divided by {s.victim_scale_m:g} inside"),
      victims="the victim vector of each buffered frame (the stream state), oldest first",
      uses_victim_change=bool(s.victim_change),
      prev_action="int32 id of the action flown since the previous frame, -1 when unknown",
      uses_prev_action=bool(s.prev_action_embed_dim),
      odometry=("velocity (m/s) and angular velocity (rad/s) in the heading frame, divided by "
                f"{s.odometry_scale:g} inside"),
      uses_odometry=bool(s.odometry_embed_dim),
      stream_state=("start with zero buffer and victims and count 0; the first frame fills the "
                    "window (frames 0, 0, ..., 0 until T have arrived)"))


def export_model(model, params, seq_len: int, height: int, width: int,
                 platforms=PLATFORMS):
  """(stream Exported, window Exported, meta dict) for batch 1, lowered for `platforms`."""
  step = streaming.make_step(model, "stream")
  state = streaming.init_state(model, params, "stream", seq_len, height, width, batch=1)

  def stream_fn(buffer, victims, count, depth_mm, victim, prev_action, odometry):
    s, logits = step(params, streaming.StreamState(buffer=buffer, victims=victims, count=count),
                     model.depth01(depth_mm)[..., None], victim, prev_action, odometry)
    return s.buffer, s.victims, s.count, logits

  def window_fn(depth_mm, victims, prev_action, odometry):
    return model.apply({"params": params}, model.depth01(depth_mm)[..., None], victims,
                       prev_action, odometry)

  f32 = jnp.float32
  spec = jax.ShapeDtypeStruct
  frame = spec((1, height, width), f32)
  victim = spec((1, 4), f32)
  buf = spec(state.buffer.shape, state.buffer.dtype)
  victims = spec((1, seq_len, 4), f32)
  cnt = spec((1,), jnp.int32)
  prev = spec((1,), jnp.int32)
  odo = spec((1, models.ODOMETRY_DIM), f32)
  window = spec((1, seq_len, height, width), f32)
  export = lambda fn: jax.export.export(jax.jit(fn), platforms=tuple(platforms))
  ex_stream = export(stream_fn)(buf, victims, cnt, frame, victim, prev, odo)
  ex_window = export(window_fn)(window, victims, prev, odo)
  meta = dict(format=EXPORT_FORMAT, seq_len=seq_len, height=height, width=width,
              stream_inputs=dict(buffer=list(buf.shape), victims=list(victims.shape), count=[1],
                                 depth_mm=list(frame.shape), victim=[1, 4], prev_action=[1],
                                 odometry=list(odo.shape)),
              stream_outputs=["buffer", "victims", "count", "logits (1, K)"],
              window_inputs=dict(depth_mm=list(window.shape), victims=list(victims.shape),
                                 prev_action=[1], odometry=list(odo.shape)),
              inputs=contract(model), model=dataclasses.asdict(model.spec),
              buffer_dtype=str(state.buffer.dtype), platforms=list(ex_stream.platforms),
              runtime=("jax.export.deserialize(bytearray(open(path, 'rb').read())).call(*args); "
                       "needs jax, numpy and flatbuffers, not jaxnav (pip install jax numpy "
                       "flatbuffers; a CUDA build of jax to run on the GPU)"))
  return ex_stream, ex_window, meta


def export_workdir(workdir, out, which: str = "best") -> pathlib.Path:
  model, params, cfg, names = checkpoint.load_model(workdir, which)
  if models.flight_only(model.spec):
    raise ExportError(f"the model of '{workdir}' {models.flight_only(model.spec)}, which the "
                      "exported functions do not take; fly it with `python -m jaxnav.fly` instead")
  ex_s, ex_w, meta = export_model(model, params, cfg.train.seq_len, cfg.camera.height,
                                  cfg.camera.width)
  # > 0: the model flies over the rule-based pilot, its log-probabilities plus this many
  # nats on the rules' action (`jaxnav.rollout.policies.rules_prior`)
  meta.update(action_names=list(names), rules_prior=float(cfg.train.rules_prior))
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
