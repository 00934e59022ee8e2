"""DroneActionNet: per-frame CNN -> ConvLSTM over time -> pool + victim embedding -> action logits.

The network owns its input contract (`ModelSpec`, saved with its checkpoint): raw z-depth in
millimetres becomes [0, 1] by `depth01`, the victim vector and the odometry are scaled inside
`readout`. Training, evaluation, flights, `predict` and `export` all go through them.
"""

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from jaxnav import schema
from jaxnav.errors import ConfigError
from jaxnav.models import backbones
from jaxnav.models import convlstm
from jaxnav.models.config import MODEL, ModelSpec
from jaxnav.render import memory

BIRDS = ("intermediates", "birds")   # where the bird head's logits (B, bird_headings) are sown
ODOMETRY_DIM = 6    # vx, vy, vz (m/s), wx, wy, wz (rad/s) in the heading frame
DTYPES = {'float32': jnp.float32, 'bfloat16': jnp.bfloat16}


def check_model_config(model_cfg) -> None:
  """Raises ConfigError naming every bad field of a `model` section (ConfigDict or dict)."""
  schema.validate(ml_collections.ConfigDict({'model': dict(model_cfg)}), (MODEL,))
  if dict(model_cfg).get('memory_directions', 4) % 4:
    raise ConfigError(f"model.memory_directions = {model_cfg['memory_directions']}: must be a "
                      "multiple of 4 (forward, left, backward and right among them)")


def clearance_directions(spec) -> int:
  """The headings of the clearance a model of `spec` (a `ModelSpec` or a `model` section)
  embeds: the memory's (`memory_directions`) where it remembers, else the ring's (`ring`
  headings) where it reads a ring, else 0 (no clearance input)."""
  if spec.memory_frames:
    return int(spec.memory_directions)
  return int(spec.ring)


def flight_only(spec) -> str | None:
  """Why a model of `spec` runs only in flight, where the simulator gives every frame's pose
  and ring (the end of "the model of DIR ..."), or None: recorded frames are enough
  (`infer.predict`, `infer.export` refuse it otherwise)."""
  if spec.memory_frames:
    return (f"remembers what it saw (model.memory_frames = {spec.memory_frames}): its memory "
            "needs the camera's pose at every frame")
  if spec.ring:
    return ("reads the clearance of the drone's ring of range cameras (model.ring, recorded "
            "with camera.ring_pixels > 0)")
  return None


def memory_spec(spec) -> memory.MemorySpec | None:
  """How a model of `spec` (a `ModelSpec`) remembers what it saw; None: it does not."""
  if not spec.memory_frames:
    return None
  return memory.MemorySpec(frames=spec.memory_frames, block=spec.memory_block,
                           directions=spec.memory_directions, radius_m=spec.memory_radius_m,
                           range_m=spec.memory_range_m)


class DroneActionNet(nn.Module):
  """CNN + ConvLSTM action classifier (seed paper, Sec. II.B), configured by one `ModelSpec`
  (the `model` config section, `jaxnav/models/config.py`).

  `__call__(depth, victim, prev_action)` is exactly `classify(encode(frames), victim,
  prev_action)`, so a streaming engine can cache `encode` outputs per frame and call
  `classify` on the window.

  victim is the victim vector (dx, dy, dz, distance) in metres, heading frame, of every
  frame of the window (B, T, 4), or of the last frame only (B, 4). The paper's model reads
  the last one. With `victim_change` it also reads the change from the frame before, which
  is what the drone's own motion did to the vector (a turn rotates it, flying on shortens
  it): the window must then hold both frames.

  prev_action (B,) int32 is the action the drone flew during the last control step (-1:
  none or unknown, e.g. the first frame). The expert's manoeuvres persist (turn until
  aligned, strafe to the gap chosen), so what was flown last tells which side of a
  hysteresis band the drone is on; a real drone knows its own last command. With
  `prev_action_embed_dim = 0` (the default) the input is ignored: the paper's model. Given
  the input, a model scores higher on recorded windows and flies worse in closed loop: it
  learns to go on with what it flew (experiments/results.md, "What the model is told").

  odometry (B, 6) float32 is the drone's velocity (m/s) and angular velocity (rad/s) in the
  heading frame at the last frame (`Env.odometry`, `dataset.odometry`): what its state
  estimator reports. Unlike the action flown last it is a measurement, the same in a
  recorded flight and in the policy's own. Used when `odometry_embed_dim > 0`; measured, it
  makes the model worse than the action input does: at rest at the start, it hovers
  (experiments/results.md, "What the model is told").

  clearance (B, D) float32, or (B, T, D) of every frame of the window, is how far the drone
  could fly level in each of D headings before it meets a point of the frames it saw
  (`render.memory`; forward, left, backward, right, ...): what lies beside and behind it,
  outside the camera's view. Used when
  `memory_frames > 0`; with `ring`, the ring of range cameras' clearance in its `ring`
  headings (`render.ring`), where the model also remembers the nearer of the two in the
  ring's headings (`rollout.policies.clearance`). With `clearance_change` it also reads the
  change from the frame before (what closes in beside the camera: a bird flying at the
  drone shortens one heading's clearance faster than the drone's own motion does), and the
  window must then hold both frames.

  With `bird_headings`, a second head on the action head's hidden layer gives logits of how
  near the nearest bird is in that many headings (`training.labels.bird_nearness`), sown as
  `BIRDS` where that collection is mutable (training): a task that makes the features the
  actions are read from tell where the birds are. Flights, `predict` and `export` never
  compute it.
  """

  spec: ModelSpec = ModelSpec()

  def __post_init__(self):
    check_model_config(dataclasses.asdict(self.spec))
    if self.spec.clearance_change and not clearance_directions(self.spec):
      raise ConfigError("model.clearance_change = True: the model reads no clearance to take the "
                        "change of; set model.memory_frames > 0, or train on a dataset whose "
                        "camera has a ring (camera.ring_pixels > 0)")
    if self.spec.ego_motion and not self.spec.clearance_change:
      raise ConfigError("model.ego_motion = True takes the drone's own motion out of the "
                        "clearance's change, which the model does not read: set "
                        "model.clearance_change = True, or model.ego_motion = False")
    super().__post_init__()

  def setup(self):
    s = self.spec
    cdtype = DTYPES[s.dtype]
    self.cnn = backbones.make_backbone(
        s.backbone, width=s.width, feature_stride=s.feature_stride, norm=s.norm, dtype=cdtype)
    self.convlstm = convlstm.ConvLSTM(
        features=s.convlstm_features, kernel_size=s.convlstm_kernel,
        peepholes=s.peepholes, forget_bias=s.forget_bias, dtype=cdtype)
    self.victim_embed = nn.Dense(s.victim_embed_dim, dtype=cdtype)
    if s.prev_action_embed_dim:
      self.prev_action_embed = nn.Embed(s.num_actions + 1, s.prev_action_embed_dim,
                                        dtype=cdtype)                   # row 0: none
    if s.odometry_embed_dim:
      self.odometry_embed = nn.Dense(s.odometry_embed_dim, dtype=cdtype)
    if clearance_directions(s):
      self.memory_embed = nn.Dense(s.memory_embed_dim, dtype=cdtype)
    self.head_fc = nn.Dense(s.head_hidden, dtype=cdtype)
    self.head_out = nn.Dense(s.num_actions, dtype=cdtype)
    if s.bird_headings:
      self.bird_out = nn.Dense(s.bird_headings, dtype=cdtype)
    self.drop = nn.Dropout(s.dropout)

  def depth01(self, depth_mm):
    """The depth input of raw uint16 z-depth in millimetres (any shape): float32 in [0, 1]
    (1 = `spec.depth_max_m`), no return (0) as 1 (`normalize_depth`)."""
    return normalize_depth(depth_mm, self.spec.depth_max_m)

  def encode(self, frames: jax.Array) -> jax.Array:
    """Per-frame CNN: frames (N, H, W, 1) in [0, 1] -> features (N, H/s, W/s, C) float32."""
    if self.spec.coord_channels:
      frames = with_coordinates(frames)
    return self.cnn(frames).astype(jnp.float32)

  def initial_carry(self, features_t: jax.Array) -> convlstm.Carry:
    """Zero ConvLSTM state for one frame of features (B, h, w, C)."""
    return self.convlstm.initial_carry(features_t)

  def lstm_step(self, carry: convlstm.Carry, features_t: jax.Array):
    """One ConvLSTM step on features (B, h, w, C) -> (carry', h' (B, h, w, F))."""
    return self.convlstm.step(carry, features_t)

  def readout(self, h_last: jax.Array, victim: jax.Array, prev_action: jax.Array | None = None,
              odometry: jax.Array | None = None, train: bool = False,
              clearance: jax.Array | None = None) -> jax.Array:
    """Last hidden state (B, h, w, F) + victim (B, T, 4) or (B, 4) metres + prev_action (B,)
    + odometry (B, 6) + clearance (B, D) -> logits (B, K)."""
    s = self.spec
    pooled = pool(h_last, s.readout)
    emb = self.victim_embed(self.victim_input(victim) / s.victim_scale_m)
    parts = [pooled.astype(emb.dtype), emb]
    if s.prev_action_embed_dim:
      if prev_action is None:
        prev_action = jnp.full(victim.shape[:1], -1, jnp.int32)
      index = jnp.clip(jnp.asarray(prev_action, jnp.int32) + 1, 0, s.num_actions)
      parts.append(self.prev_action_embed(index).astype(emb.dtype))
    if s.odometry_embed_dim:
      if odometry is None:
        raise ValueError('this model takes the drone\'s odometry (model.odometry_embed_dim > 0): '
                         'pass odometry (B, 6)')
      parts.append(self.odometry_embed(odometry.astype(jnp.float32) / s.odometry_scale)
                   .astype(emb.dtype))
    if clearance_directions(s):
      if clearance is None:
        raise ValueError('this model reads the clearance around the drone (model.memory_frames '
                         f'> 0 or model.ring): pass clearance (B, {clearance_directions(s)}) '
                         '(render.memory.clearance, render.ring.observe)')
      parts.append(self.memory_embed(self.clearance_input(clearance, odometry)
                                     / s.memory_range_m).astype(emb.dtype))
    x = jnp.concatenate(parts, axis=-1)
    x = self.drop(x, deterministic=not train)
    x = nn.relu(self.head_fc(x))
    x = self.drop(x, deterministic=not train)
    if s.bird_headings and (self.is_initializing() or self.is_mutable_collection(BIRDS[0])):
      self.sow(*BIRDS, self.bird_out(x).astype(jnp.float32))
    return self.head_out(x).astype(jnp.float32)

  def victim_input(self, victim: jax.Array) -> jax.Array:
    """Victim vectors (B, T, 4) or (B, 4) -> what the model embeds: the last vector (B, 4),
    and with `victim_change` its change since the frame before as well (B, 8)."""
    return self._last_and_change(victim, 'victim_change', "the victim vector's", '4')

  def clearance_input(self, clearance: jax.Array, odometry: jax.Array | None = None) -> jax.Array:
    """Clearance (B, T, D) or (B, D) metres -> what the model embeds: the last frame's (B, D),
    and with `clearance_change` its change since the frame before as well (B, 2 D). With
    `ego_motion` the change is what the drone's own motion does not explain: flying at v
    toward heading h (unit u_h, counterclockwise from forward) shortens the clearance to
    still scenery there by v . u_h per second, which is added back wherever the heading saw
    something (below `memory_range_m`) in both frames; odometry (B, 6): the velocity in the
    heading frame at the last frame."""
    out = self._last_and_change(clearance, 'clearance_change', "the clearance's", 'D')
    s = self.spec
    if not s.ego_motion:
      return out
    if odometry is None:
      raise ValueError("this model takes the drone's own motion out of the clearance's change "
                       "(model.ego_motion): pass odometry (B, 6)")
    values = jnp.asarray(clearance, jnp.float32)
    d = values.shape[-1]
    seen = (values[:, -1] < s.memory_range_m) & (values[:, -2] < s.memory_range_m)
    angle = memory.bearings(d)
    odometry = jnp.asarray(odometry, jnp.float32)
    toward = odometry[:, :1] * np.cos(angle) + odometry[:, 1:2] * np.sin(angle)   # (B, D) m/s
    own = jnp.where(seen, toward * s.frame_dt_s, 0.0)
    return out.at[:, d:].add(s.victim_change_gain * own)

  def _last_and_change(self, values, field: str, what: str, width: str) -> jax.Array:
    """The last frame's values of (B, T, n) or (B, n), and where `spec.<field>` is set their
    change since the frame before times `victim_change_gain` beside them (B, 2 n)."""
    values = jnp.asarray(values, jnp.float32)
    last = values[:, -1] if values.ndim == 3 else values
    if not getattr(self.spec, field):
      return last
    if values.ndim != 3 or values.shape[1] < 2:
      raise ValueError(f'this model reads {what} change (model.{field}): pass the values of a '
                       f'window of >= 2 frames (B, T, {width}), got shape {tuple(values.shape)}')
    return jnp.concatenate([last, self.spec.victim_change_gain * (last - values[:, -2])], axis=-1)

  def classify(self, features: jax.Array, victim: jax.Array, prev_action: jax.Array | None = None,
               odometry: jax.Array | None = None, train: bool = False,
               clearance: jax.Array | None = None) -> jax.Array:
    """Cached features (B, T, h, w, C) + victim (B, T, 4) or (B, 4) + prev_action (B,) +
    odometry (B, 6) -> logits (B, K) float32."""
    _, hs = self.convlstm(features)
    return self.readout(hs[:, -1], victim, prev_action, odometry, train, clearance)

  def __call__(self, depth: jax.Array, victim: jax.Array, prev_action: jax.Array | None = None,
               odometry: jax.Array | None = None, train: bool = False,
               clearance: jax.Array | None = None) -> jax.Array:
    """Depth (B, T, H, W, 1) in [0, 1] + victim (B, T, 4) or (B, 4) + prev_action (B,) +
    odometry (B, 6) -> logits (B, K) float32.

    Dropout (train=True, dropout > 0) needs `rngs={'dropout': key}`.
    """
    b, t = depth.shape[:2]
    feats = self.encode(depth.reshape((b * t,) + depth.shape[2:]))
    feats = feats.reshape((b, t) + feats.shape[1:])
    return self.classify(feats, victim, prev_action, odometry, train, clearance)

  def unrolled(self, depth, victim, prev_action=None, odometry=None, train: bool = False,
               clearance=None):
    """`__call__` with the ConvLSTM steps unrolled in Python (same params, same math): the
    training and evaluation forward pass (`model.apply(..., method="unrolled")`).

    XLA:CPU runs the gradient of a convolution inside a `scan` ~30x slower than unrolled
    (13.7 s vs 1.1 s per step at B=32, T=10 on 2 cores), and T is small and static.
    """
    b, t = depth.shape[:2]
    feats = self.encode(depth.reshape((b * t,) + depth.shape[2:]))
    feats = feats.reshape((b, t) + feats.shape[1:])
    carry = self.initial_carry(feats[:, 0])
    for i in range(t):
      carry, h = self.lstm_step(carry, feats[:, i])
    return self.readout(h, victim, prev_action, odometry, train, clearance)


def pool(h: jax.Array, readout: str) -> jax.Array:
  """The hidden state (B, h, w, F) as the head's (B, D) input (`model.readout`): "mean" over
  the map (D = F); "profiles", the means over the rows and over the columns side by side
  (D = (w + h) F: across, which columns hold a near return; up, which rows); "flatten", every
  cell (D = h w F)."""
  if readout == 'mean':
    return jnp.mean(h, axis=(1, 2))
  if readout == 'profiles':
    b = h.shape[0]
    return jnp.concatenate([jnp.mean(h, axis=1).reshape(b, -1), jnp.mean(h, axis=2).reshape(b, -1)],
                           axis=-1)
  if readout == 'flatten':
    return h.reshape(h.shape[0], -1)
  raise ValueError(f'unknown model.readout {readout!r}')


def with_coordinates(frames: jax.Array) -> jax.Array:
  """Depth frames (N, H, W, 1) -> (N, H, W, 5): depth d, pixel coordinates x, y in [-1, 1]
  (x right, y up) and d * x, d * y.

  A pinhole camera sees a point at lateral offset d * x * tan(fovx / 2) and vertical offset
  d * y * tan(fovy / 2) (d in units of max range), so "is this pixel inside the tube the
  drone flies through" becomes a threshold on a linear function of the channels, which one
  convolution can learn. Convolutions alone are blind to where a pixel is, and a global
  average pool afterwards keeps them so (CoordConv, Liu et al. 2018).
  """
  _, h, w, _ = frames.shape
  x = (jnp.arange(w, dtype=jnp.float32) + 0.5) / w * 2.0 - 1.0
  y = 1.0 - (jnp.arange(h, dtype=jnp.float32) + 0.5) / h * 2.0
  yy, xx = jnp.meshgrid(y, x, indexing='ij')
  grid = jnp.broadcast_to(jnp.stack([xx, yy], -1), frames.shape[:-1] + (2,)).astype(frames.dtype)
  return jnp.concatenate([frames, grid, frames * grid], axis=-1)


def build_model(model_cfg) -> DroneActionNet:
  """DroneActionNet from a `model` config section (ConfigDict or dict), validated."""
  check_model_config(model_cfg)
  return DroneActionNet(ModelSpec(**dict(model_cfg)))


def normalize_depth(depth_mm, max_range_m: float):
  """uint16 depth in millimetres -> float32 in [0, 1] (1 = max range); 0 (no return) -> 1.0.

  NumPy in, NumPy out; JAX in, JAX out.
  """
  xp = np if isinstance(depth_mm, np.ndarray) else jnp
  d = depth_mm.astype(xp.float32) / (1000.0 * max_range_m)
  d = xp.where(depth_mm == 0, 1.0, d)
  return xp.clip(d, 0.0, 1.0).astype(xp.float32)


def over_prior(logits, bonus=None):
  """(..., K) the scores of a policy that flies the model over a prior: its log-probabilities
  plus `bonus` (..., K) nats per action (the rules' action: `rollout.policies.rules_prior`);
  bonus None: the logits. Training over the rules (`train.rules_prior`) scores the same."""
  return logits if bonus is None else jax.nn.log_softmax(logits) + bonus


def count_params(params) -> int:
  """Total number of scalars in a params pytree."""
  return int(sum(np.prod(np.shape(x)) for x in jax.tree_util.tree_leaves(params)))
