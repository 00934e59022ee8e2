"""TrainState pytree and the pure, jitted Adam + (weighted) cross-entropy step (Algorithm 1)."""

from __future__ import annotations

import functools
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxnav import models, training
from jaxnav.infer import streaming
from jaxnav.training import parallel, windows

KEY_IMPL = "rbg"   # threefry init of a conv net compiles ~5x slower on CPU


class TrainState(flax.struct.PyTreeNode):
  params: Any
  opt_state: Any
  step: jax.Array          # () int32, optimizer steps taken
  rng: jax.Array           # raw key data (KEY_IMPL), split once per step for dropout


def make_key(seed: int) -> jax.Array:
  return jax.random.key(seed, impl=KEY_IMPL)


def make_optimizer(learning_rate: float, schedule: str = "constant",
                   total_steps: int | None = None) -> optax.GradientTransformation:
  """Adam at a constant rate, or cosine-decayed to 5% of it over total_steps.

  The schedule's position is a count in the optimizer state, so a resumed run goes on
  from where it stopped.
  """
  if schedule == "constant":
    return optax.adam(learning_rate)
  if schedule == "cosine":
    if not total_steps or total_steps < 1:
      raise ValueError("a cosine schedule needs total_steps >= 1")
    return optax.adam(optax.cosine_decay_schedule(learning_rate, total_steps, alpha=0.05))
  raise ValueError(f"unknown learning-rate schedule {schedule!r}; one of {training.LR_SCHEDULES}")


def init_params(model: models.DroneActionNet, seq_len: int, height: int, width: int, seed: int):
  """Model parameters from train.seed (the same seed always gives the same parameters)."""
  key = jax.random.fold_in(make_key(seed), 0)
  depth = jnp.zeros((1, seq_len, height, width, 1), jnp.float32)
  victim = jnp.zeros((1, seq_len, 4), jnp.float32)
  odometry = jnp.zeros((1, models.ODOMETRY_DIM), jnp.float32)
  return jax.jit(lambda k: model.init(k, depth, victim, odometry=odometry))(key)["params"]


def create_train_state(model, tx, seq_len: int, height: int, width: int, seed: int) -> TrainState:
  params = init_params(model, seq_len, height, width, seed)
  rng = jax.random.key_data(jax.random.fold_in(make_key(seed), 1))
  return TrainState(params=params, opt_state=tx.init(params), step=jnp.zeros((), jnp.int32),
                    rng=rng)


def abstract_params(model, seq_len: int, height: int, width: int):
  """Shapes/dtypes of the params pytree without computing it (for restoring checkpoints)."""
  depth = jax.ShapeDtypeStruct((1, seq_len, height, width, 1), jnp.float32)
  victim = jax.ShapeDtypeStruct((1, seq_len, 4), jnp.float32)
  odometry = jax.ShapeDtypeStruct((1, models.ODOMETRY_DIM), jnp.float32)
  return jax.eval_shape(lambda k, d, v, o: model.init(k, d, v, odometry=o),
                        make_key(0), depth, victim, odometry)["params"]


def weighted_cross_entropy(logits, labels, weights, sample_weights=None):
  """sum_i w_i CE_i / sum_i w_i with w_i = weights[y_i] * sample_weights_i (PyTorch's weighted
  mean); both None is plain CE (Eq. 3)."""
  ce = optax.softmax_cross_entropy_with_integer_labels(logits, labels)
  if weights is None and sample_weights is None:
    return jnp.mean(ce)
  w = jnp.ones_like(ce) if weights is None else weights[labels]
  w = w if sample_weights is None else w * sample_weights
  return jnp.sum(w * ce) / jnp.maximum(jnp.sum(w), 1e-12)


def unrolled_logits(module, depth, victim, prev_action=None, odometry=None, train: bool = False):
  """`DroneActionNet.__call__` with the ConvLSTM steps unrolled in Python (same params, same math).

  Used through `model.apply(..., method=unrolled_logits)`: XLA:CPU runs the gradient of a
  convolution inside a `scan` ~30x slower than unrolled (13.7 s vs 1.1 s per step at
  B=32, T=10 on 2 cores), and T is small and static.
  """
  b, t = depth.shape[:2]
  feats = module.encode(depth.reshape((b * t,) + depth.shape[2:]))
  feats = feats.reshape((b, t) + feats.shape[1:])
  carry = module.initial_carry(feats[:, 0])
  for i in range(t):
    carry, h = module.lstm_step(carry, feats[:, i])
  return module.readout(h, victim, prev_action, odometry, train)


def model_inputs(batch, max_range_m: float):
  """uint16 depth (B, T, H, W) mm -> float (B, T, H, W, 1) in [0, 1]; victim, prev_action and
  odometry as is."""
  return (models.normalize_depth(batch["depth_mm"], max_range_m)[..., None], batch["victim"],
          batch["prev_action"], batch["odometry"])


# y -> -y: velocity (vx, -vy, vz); angular velocity, a pseudovector, (-wx, wy, -wz)
MIRROR_ODOMETRY = (1.0, -1.0, 1.0, -1.0, 1.0, -1.0)


def mirror_batch(key, depth, victim, prev_action, odometry, label, perm, prob: float):
  """Each window, with probability prob, as seen in the left-right mirror world: frames
  flipped, the victim's dy negated, odometry mirrored, actions (label and the one flown
  last) mirrored by perm."""
  flip = jax.random.uniform(key, label.shape) < prob
  perm = jnp.asarray(perm)
  depth = jnp.where(flip[:, None, None, None, None], depth[:, :, :, ::-1], depth)
  along = (-1,) + (1,) * (victim.ndim - 1)                             # victim (B, [T,] 4)
  victim = jnp.where(flip.reshape(along), victim * jnp.array([1.0, -1.0, 1.0, 1.0]), victim)
  prev_action = jnp.where(flip & (prev_action >= 0), perm[jnp.maximum(prev_action, 0)], prev_action)
  odometry = jnp.where(flip[:, None], odometry * jnp.array(MIRROR_ODOMETRY), odometry)
  return depth, victim, prev_action, odometry, jnp.where(flip, perm[label], label)


def train_step(state: TrainState, batch, *, model, tx, max_range_m: float, class_weights=None,
               prev_action_dropout: float = 0.0, mirror=None, mirror_prob: float = 0.0,
               logit_prior=None, change_weight: float = 1.0):
  """One Adam step on a batch {depth_mm (B,T,H,W) uint16, victim (B,T,4), prev_action (B,),
  odometry (B,6), label (B,)}.

  mirror: (K,) the mirror permutation of the actions, used on mirror_prob of the windows.
  logit_prior: (K,) log class frequencies added to the logits inside the loss only (logit-
  adjusted loss, Menon et al. 2021): the model's own logits then rank classes as if they
  were balanced, without reweighting any sample.
  change_weight: the loss weight of windows whose label differs from the action flown last
  (the first frame of a manoeuvre, where the image has barely changed; 1 = plain).
  Returns (new state, {'loss', 'accuracy'}) and is pure: jit it with the state donated.
  """
  rng, dropout_key, hide_key = jax.random.split(
      jax.random.wrap_key_data(state.rng, impl=KEY_IMPL), 3)
  depth, victim, prev_action, odometry = model_inputs(batch, max_range_m)
  label = batch["label"]
  changes = None
  if change_weight != 1.0:   # before the flown action is hidden; mirroring keeps (in)equality
    changes = jnp.where((prev_action >= 0) & (label != prev_action), change_weight, 1.0)
  if prev_action_dropout > 0:   # teach the "not known" input (-1): recorded frames, first frames
    hide = jax.random.uniform(hide_key, prev_action.shape) < prev_action_dropout
    prev_action = jnp.where(hide, -1, prev_action)
  if mirror is not None and mirror_prob > 0:
    depth, victim, prev_action, odometry, label = mirror_batch(
        jax.random.fold_in(hide_key, 1), depth, victim, prev_action, odometry, label, mirror,
        mirror_prob)

  def loss_fn(params):
    logits = model.apply({"params": params}, depth, victim, prev_action, odometry, train=True,
                         rngs={"dropout": dropout_key}, method=unrolled_logits)
    fitted = logits if logit_prior is None else logits + logit_prior
    return weighted_cross_entropy(fitted, label, class_weights, changes), logits

  (loss, logits), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
  updates, opt_state = tx.update(grads, state.opt_state, state.params)
  params = optax.apply_updates(state.params, updates)
  acc = jnp.mean(jnp.argmax(logits, -1) == label)
  new = TrainState(params=params, opt_state=opt_state, step=state.step + 1,
                   rng=jax.random.key_data(rng))
  return new, dict(loss=loss, accuracy=acc)


def make_train_step(model, tx, max_range_m: float, seq_len: int, class_weights=None,
                    indexed: bool = True, prev_action_dropout: float = 0.0, mirror=None,
                    mirror_prob: float = 0.0, logit_prior=None, change_weight: float = 1.0,
                    mesh=None):
  """The jitted step. indexed=True: step(state, data, idx) gathers the windows on the device
  from a split held there; indexed=False: step(state, batch) on a host-gathered batch.

  mesh: a `parallel.data_mesh`; the state and data then come replicated and idx / batch
  sharded on 'data' (`parallel.replicate`, `parallel.shard_batch`), and each device gathers
  and runs its share of the windows. None: one device, as before.
  """
  cw = None if class_weights is None else jnp.asarray(class_weights, jnp.float32)
  step = functools.partial(train_step, model=model, tx=tx, max_range_m=max_range_m,
                           class_weights=cw, prev_action_dropout=float(prev_action_dropout),
                           mirror=None if mirror is None else np.asarray(mirror, np.int32),
                           mirror_prob=float(mirror_prob), change_weight=float(change_weight),
                           logit_prior=None if logit_prior is None else jnp.asarray(logit_prior, jnp.float32))
  if mesh is None:
    if indexed:
      return jax.jit(lambda state, data, idx: step(state, windows.gather(data, idx, seq_len)),
                     donate_argnums=0)
    return jax.jit(step, donate_argnums=0)
  repl, rows = parallel.replicated(mesh), parallel.batch_sharded(mesh)
  if indexed:
    return jax.jit(lambda state, data, idx: step(state, _gather_rows(data, idx, seq_len, rows)),
                   in_shardings=(repl, repl, rows), out_shardings=(repl, repl), donate_argnums=0)
  return jax.jit(step, in_shardings=(repl, rows), out_shardings=(repl, repl), donate_argnums=0)


def _gather_rows(data, idx, seq_len: int, rows):
  """The windows of idx, kept split along the batch like idx (where each device gathers)."""
  return jax.lax.with_sharding_constraint(windows.gather(data, idx, seq_len), rows)


def make_predict(model, max_range_m: float, seq_len: int, indexed: bool = True, mesh=None):
  """Jitted logits: predict(params, data, idx) (device split) or predict(params, batch).

  mesh: as in `make_train_step` (params and data replicated, idx / batch sharded); the
  logits come back replicated, readable on every process.
  """

  def logits_of(params, batch):
    depth, victim, prev_action, odometry = model_inputs(batch, max_range_m)
    return model.apply({"params": params}, depth, victim, prev_action, odometry, train=False,
                       method=unrolled_logits)

  if mesh is None:
    if indexed:
      return jax.jit(lambda params, data, idx: logits_of(params, windows.gather(data, idx, seq_len)))
    return jax.jit(logits_of)
  repl, rows = parallel.replicated(mesh), parallel.batch_sharded(mesh)
  if indexed:
    return jax.jit(lambda params, data, idx: logits_of(params, _gather_rows(data, idx, seq_len, rows)),
                   in_shardings=(repl, repl, rows), out_shardings=repl)
  return jax.jit(logits_of, in_shardings=(repl, rows), out_shardings=repl)


def predict_split(predict, params, split: windows.Split, batch_size: int,
                  mesh=None) -> np.ndarray:
  """(num_windows, K) float32 logits of every window of a split, in window order.

  mesh: the one `predict` was made with; batches are then a multiple of its device count.
  """
  if split.num_windows == 0:
    raise ValueError(f"the split has no {split.seq_len}-frame windows")
  n = parallel.num_devices(mesh)
  batch_size = min(batch_size, -(-split.num_windows // n) * n)
  idx, mask = windows.eval_batches(split, batch_size)
  outs = [predict(params, *args) for args in split.iter_batch_args(idx, mesh)]
  logits = np.concatenate([np.asarray(o) for o in outs])
  return logits[mask.ravel()]


class EpisodeStreams:
  """A split's episodes laid out side by side as streams, once, for `logits` every epoch.

  Frames are stored in (episode, step) order: each episode becomes one column, its frames
  the rows, in blocks of `episodes_per_call` columns (the last one padded with empty
  streams: depth 0 = no return). Only the layout is kept; each block's frames are read
  from the split when it runs, so a split left in its memory-mapped shards costs one
  block of host memory, not the whole split.
  """

  def __init__(self, s: windows.Split, episodes_per_call: int = 256):
    episodes, first, col = np.unique(s.episode, return_index=True, return_inverse=True)
    row = np.arange(len(col)) - first[col]
    self.steps, self.width = int(row.max()) + 1, min(len(episodes), episodes_per_call)
    # the depth frames stay where the split keeps them; victims and odometry are a few floats
    self.fields = (s.host_depth, np.asarray(s.data["victim"]), np.asarray(s.data["odometry"]))
    ends = np.asarray(s.ends)
    self.num_windows = len(ends)
    self.blocks = []                  # (frames, their rows and columns, windows, rows, cols)
    for start in range(0, len(episodes), self.width):
      sel = np.flatnonzero((col >= start) & (col < start + self.width))
      here = np.flatnonzero((col[ends] >= start) & (col[ends] < start + self.width))
      self.blocks.append((sel, row[sel], col[sel] - start, here, row[ends[here]],
                          col[ends[here]] - start))

  def _laid_out(self, sel, rows, cols) -> tuple:
    """Each field's frames `sel` as (steps, width, ...), zeros where a stream has none."""
    out = []
    for values in self.fields:
      frames = np.asarray(values[sel])
      laid = np.zeros((self.steps, self.width) + frames.shape[1:], frames.dtype)
      laid[rows, cols] = frames
      out.append(laid)
    return tuple(out)

  def logits(self, stream_fn, params, max_range_m: float, mesh=None) -> np.ndarray:
    """(W, K) logits at the split's window ends, each stream fed its own predictions
    (`stream_fn` = `streaming.make_stream_fn(model, seq_len)`).

    mesh: params replicated on it; the streams are then replicated too and every device
    runs them all (cheap next to training, and readable on every process).
    """
    out = None
    for sel, frame_rows, frame_cols, here, rows, cols in self.blocks:
      depth, victims, odo = parallel.replicate(self._laid_out(sel, frame_rows, frame_cols), mesh)
      logits = np.asarray(stream_fn(params, models.normalize_depth(jnp.asarray(depth), max_range_m),
                                    victims, None, odo))
      if out is None:
        out = np.zeros((self.num_windows, logits.shape[-1]), np.float32)
      out[here] = logits[rows, cols]
    return out


def own_logits(model, params, s: windows.Split, max_range_m: float, seq_len: int,
               stream_fn=None, episodes_per_call: int = 256) -> np.ndarray:
  """(W, K) logits at the split's window ends when every episode is streamed through the
  model with its own previous prediction as the action flown last (no flight log).

  The windowed evaluation gives the model the action the expert's drone flew; a policy
  flying on its own has only what it predicted itself, so an error at a manoeuvre's first
  frame is fed back into the next. The frames are the recorded ones (this is not closed
  loop: the drone's path does not change), all episodes streamed side by side
  (`EpisodeStreams`; build one to reuse the layout, as training does every epoch).
  stream_fn: `streaming.make_stream_fn(model, seq_len)`, to reuse its compilation;
  episodes_per_call: streams per call (the last call is padded to as many).
  """
  run = stream_fn or streaming.make_stream_fn(model, seq_len)
  return EpisodeStreams(s, episodes_per_call).logits(run, params, max_range_m)
