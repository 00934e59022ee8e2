"""Per-frame inference (Algorithm 2 as a stream): a ring buffer of the last T inputs, one pure step.

The buffer holds each frame's victim vector beside it (and its clearance, for a model that
reads one), so a model that reads the vector's change (`model.victim_change`, or the
clearance's, `model.clearance_change`) gets, from the T-th frame on, the same window in a
stream as in training (before, the padded window's change is 0: a drone that has not moved).

Two modes share one state layout and give the same logits:
  'stream'  the buffer holds CNN feature maps; each new frame costs one `encode` pass, then
            the ConvLSTM (`classify`) runs over the T cached maps in time order.
  'window'  the paper's procedure: the buffer holds raw frames and the whole T-frame window
            is recomputed (`model.__call__`) every frame.

Before T frames have arrived the window is padded with the FIRST frame of the stream
(frames 0, 0, ..., 0, 1, .., i), the same as feeding a stream that started with T-1 copies
of its first frame; those outputs are flagged by `state.count < T` (see `is_padded`).

Every step is batched over B independent streams (leading batch dim); `count` is per stream
so `reset` can restart one stream without touching the others.
"""

from __future__ import annotations

import functools

from typing import Any

import flax
import jax
import jax.numpy as jnp

from jaxnav.models.net import clearance_directions

MODES = ('stream', 'window')


@flax.struct.dataclass
class StreamState:
  buffer: jax.Array   # (B, T, ...) features ('stream') or frames ('window'); slot = count % T
  victims: jax.Array  # (B, T, 4) the victim vector of each buffered frame, same slots
  count: jax.Array    # (B,) int32 frames seen so far
  clearances: Any = None   # (B, T, D) the clearance of each buffered frame (None: no input)


def _item_shape(model, params, mode: str, height: int, width: int):
  if mode == 'window':
    return (height, width, 1), jnp.float32
  out = jax.eval_shape(lambda p, x: model.apply({'params': p}, x, method=model.encode),
                       params, jax.ShapeDtypeStruct((1, height, width, 1), jnp.float32))
  return out.shape[1:], out.dtype


def init_state(model, params, mode: str, seq_len: int, height: int, width: int,
               batch: int = 1) -> StreamState:
  """An empty state for `batch` streams of (height, width) depth frames and a T = seq_len window."""
  if mode not in MODES:
    raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
  shape, dtype = _item_shape(model, params, mode, height, width)
  directions = clearance_directions(model.spec)
  return StreamState(buffer=jnp.zeros((batch, seq_len) + tuple(shape), dtype),
                     victims=jnp.zeros((batch, seq_len, 4), jnp.float32),
                     count=jnp.zeros((batch,), jnp.int32),
                     clearances=(jnp.zeros((batch, seq_len, directions), jnp.float32)
                                 if directions else None))


def reset(state: StreamState, which: jax.Array) -> StreamState:
  """Restarts the streams where `which` (B,) bool is True (their next frame pads the window)."""
  return state.replace(count=jnp.where(which, 0, state.count))


def is_padded(state: StreamState) -> jax.Array:
  """(B,) bool: the last output used padding (fewer than T real frames so far)."""
  return state.count < state.buffer.shape[1]


def _push(state: StreamState, item: jax.Array, victim: jax.Array,
          clearance: jax.Array | None = None) -> StreamState:
  """Writes item (B, ...), victim (B, 4) and clearance (B, D) (where the state buffers one)
  at slot count % T; the first item of a stream fills every slot."""
  t = state.buffer.shape[1]
  slot = (jax.nn.one_hot(state.count % t, t, dtype=jnp.bool_)
          | (state.count == 0)[:, None])                                # (B, T)

  def write(buffer, x):
    mask = slot.reshape(slot.shape + (1,) * (x.ndim - 1))
    return jnp.where(mask, x[:, None].astype(buffer.dtype), buffer)
  clearances = state.clearances
  if clearances is not None:
    if clearance is None:
      raise ValueError('this model reads the clearance around the drone: pass clearance (B, '
                       f'{clearances.shape[-1]}) with every frame')
    clearances = write(clearances, clearance)
  return StreamState(buffer=write(state.buffer, item), victims=write(state.victims, victim),
                     count=state.count + 1, clearances=clearances)


def _in_time_order(buffer: jax.Array, count: jax.Array) -> jax.Array:
  t = buffer.shape[1]
  idx = (count[:, None] + jnp.arange(t)[None]) % t                      # oldest slot = count % T
  return jnp.take_along_axis(buffer, idx.reshape(idx.shape + (1,) * (buffer.ndim - 2)), axis=1)


def ordered(state: StreamState) -> jax.Array:
  """The buffer in time order (oldest first): (B, T, ...)."""
  return _in_time_order(state.buffer, state.count)


def ordered_victims(state: StreamState) -> jax.Array:
  """The buffered victim vectors in time order (oldest first): (B, T, 4)."""
  return _in_time_order(state.victims, state.count)


def ordered_clearances(state: StreamState) -> jax.Array | None:
  """The buffered clearances in time order (oldest first): (B, T, D); None: none buffered."""
  return None if state.clearances is None else _in_time_order(state.clearances, state.count)


def _step(model, mode, params, state, frame, victim, prev_action=None, odometry=None,
          clearance=None):
  variables = {'params': params}
  single = frame.ndim == 3
  if single:
    frame, victim = frame[None], victim[None]
    prev_action = None if prev_action is None else jnp.reshape(prev_action, (1,))
    odometry = None if odometry is None else odometry[None]
    clearance = None if clearance is None else clearance[None]
  if mode == 'stream':
    feat = model.apply(variables, frame, method=model.encode)           # (B, h, w, C)
    state = _push(state, feat, victim, clearance)
    logits = model.apply(variables, ordered(state), ordered_victims(state), prev_action,
                         odometry, clearance=ordered_clearances(state), method=model.classify)
  else:
    state = _push(state, frame, victim, clearance)
    logits = model.apply(variables, ordered(state), ordered_victims(state), prev_action, odometry,
                         clearance=ordered_clearances(state))
  return state, (logits[0] if single else logits)


def make_step(model, mode: str = 'stream'):
  """A pure step(params, state, frame, victim) -> (state, logits).

  Args:
    model: a `DroneActionNet`.
    mode: 'stream' (cached features) or 'window' (recompute the T-frame window).

  Returns:
    step: frame (H, W, 1) or (B, H, W, 1) normalised depth in [0, 1] (`normalize_depth`),
    victim (4,) or (B, 4) metres, optional prev_action () or (B,) int32 (the action flown
    since the last frame; -1 or None: unknown), odometry (6,) or (B, 6) (needed by a model
    with `odometry_embed_dim > 0`), clearance (D,) or (B, D) (needed by a model with
    `memory_frames > 0`) -> logits (K,) or (B, K) float32. Not jitted: wrap it in
    `jax.jit` (`donate_argnums=1` to reuse the buffer). Without a batch dim the state must
    have been made with batch=1.
  """
  if mode not in MODES:
    raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
  return functools.partial(_step, model, mode)


def run_sequence(step, params, state: StreamState, frames: jax.Array, victims: jax.Array,
                 prev_actions: jax.Array | None = None, odometry: jax.Array | None = None,
                 clearance: jax.Array | None = None):
  """Scans `step` over frames (N, B, H, W, 1) / victims (N, B, 4): (state, logits (N, B, K)).

  prev_actions (N, B) int32: the action flown before each frame. None: the policy flies
  what it predicts, so each frame gets the argmax of the previous frame's logits (-1 first),
  as in closed loop. odometry (N, B, 6), clearance (N, B, D): the drone's at each frame (None:
  not given).
  """
  if prev_actions is not None:
    def given(s, xs):
      frame, victim, prev, odo, clear = xs
      return step(params, s, frame, victim, prev, odo, clear)
    return jax.lax.scan(given, state, (frames, victims, prev_actions, odometry, clearance))

  def fed_back(carry, xs):
    s, prev = carry
    frame, victim, odo, clear = xs
    s, logits = step(params, s, frame, victim, prev, odo, clear)
    return (s, jnp.argmax(logits, -1).astype(jnp.int32)), logits
  start = jnp.full(victims.shape[1:2], -1, jnp.int32)
  (state, _), logits = jax.lax.scan(fed_back, (state, start),
                                    (frames, victims, odometry, clearance))
  return state, logits


def make_stream_fn(model, seq_len: int):
  """A jitted fn(params, depth01, victims, prev_actions, odometry) -> logits (N, B, K) of B
  independent streams of N frames in 'stream' mode, compiled once per input shape.

  depth01 (N, B, H, W) normalised depth in [0, 1]; victims (N, B, 4) metres; prev_actions
  (N, B) int32, the action flown before each frame (-1: unknown). None: every stream is fed
  its own previous prediction, as a policy that flies what it predicts would be. odometry
  (N, B, 6) or None (only a model with `odometry_embed_dim > 0` needs it); clearance (N, B, D)
  or None (only a model with `memory_frames > 0` needs it).
  """
  step = make_step(model, 'stream')

  @jax.jit
  def run(params, depth01, victims, prev_actions=None, odometry=None, clearance=None):
    n, b, h, w = depth01.shape
    state = init_state(model, params, 'stream', seq_len, h, w, batch=b)
    return run_sequence(step, params, state, depth01[..., None], victims, prev_actions,
                        odometry, clearance)[1]

  return run


def stream_logits(model, params, seq_len: int, depth01, victims, prev_actions=None,
                  odometry=None, clearance=None) -> jax.Array:
  """`make_stream_fn` applied once (see there for the arguments)."""
  prev = None if prev_actions is None else jnp.asarray(prev_actions, jnp.int32)
  odo = None if odometry is None else jnp.asarray(odometry, jnp.float32)
  clear = None if clearance is None else jnp.asarray(clearance, jnp.float32)
  return make_stream_fn(model, seq_len)(params, jnp.asarray(depth01, jnp.float32),
                                        jnp.asarray(victims, jnp.float32), prev, odo, clear)
