"""DroneActionNet: per-frame CNN -> ConvLSTM over time -> pool + victim embedding -> action logits."""


import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from jaxnav.models import backbones
from jaxnav.models import convlstm

# The victim vector (dx, dy, dz, distance) in metres, heading frame, is divided by this
# inside the model, so a victim 20 m away has unit distance.
VICTIM_SCALE_M = 20.0
# The odometry (vx, vy, vz m/s, wx, wy, wz rad/s, heading frame) is divided by this: about
# the largest speed and turn rate the default action table commands.
ODOMETRY_SCALE = 2.0
ODOMETRY_DIM = 6
# The victim vector's change between the last two frames is multiplied by this before the
# common scaling: at 10 frames/s (sim.control_dt_s = 0.1) it is then the rate of change per
# second. The model learns the change per frame, so it expects frames at the rate it was
# trained on (as a model reading image motion does).
VICTIM_CHANGE_GAIN = 10.0

DTYPES = {'float32': jnp.float32, 'bfloat16': jnp.bfloat16}
FEATURE_STRIDES = (8, 16)


def default_model_config() -> ml_collections.ConfigDict:
  """The `model` config; `num_actions` is overwritten by the trainer from the action table."""
  return ml_collections.ConfigDict(dict(
      backbone='small_cnn',        # 'small_cnn' | 'mobilenet_v3_small'
      width=1.0,                   # channel multiplier of the backbone
      feature_stride=8,            # 8 | 16: backbone output stride (64x64 -> 8x8 or 4x4)
      coord_channels=False,        # also feed pixel coordinates x, y and depth * x, depth * y
                                   # (CoordConv; no gain measured: configs/sweeps/coords.py)
      norm='group',                # 'group' | 'none' (no BatchNorm: train == eval == streaming)
      convlstm_features=64,        # hidden/cell channels
      convlstm_kernel=3,           # odd
      peepholes=False,             # Shi et al. peepholes; tie params to the feature-map size
      forget_bias=1.0,             # added to the forget-gate pre-activation
      victim_embed_dim=32,
      victim_change=False,         # also embed the victim vector's change between the last
                                   # two frames of the window (needs train.seq_len >= 2)
      prev_action_embed_dim=0,     # embedding of the action flown last (0: not an input; the
                                   # paper's model, and the better flier: results.md, session 7)
      odometry_embed_dim=0,        # embedding of the drone's velocity and turn rate (0: not an input)
      head_hidden=128,
      dropout=0.1,                 # on the fused vector and the head's hidden layer, train only
      dtype='float32',             # compute dtype: 'float32' | 'bfloat16'; params stay float32
      num_actions=9,               # the paper's nine actions
  ))


def validate_model_config(cfg) -> None:
  """Raises ValueError naming the first bad field of a `model` config (ConfigDict or dict)."""
  cfg = dict(cfg)
  known = set(default_model_config().keys())
  extra = sorted(set(cfg) - known)
  if extra:
    raise ValueError(f'unknown model config field(s) {extra}; known: {sorted(known)}')
  missing = sorted(known - set(cfg))
  if missing:
    raise ValueError(f'missing model config field(s) {missing}')
  if cfg['backbone'] not in backbones.BACKBONES:
    raise ValueError(f"model.backbone={cfg['backbone']!r}: expected one of {sorted(backbones.BACKBONES)}")
  if cfg['feature_stride'] not in FEATURE_STRIDES:
    raise ValueError(f"model.feature_stride={cfg['feature_stride']!r}: expected one of {FEATURE_STRIDES}")
  if cfg['norm'] not in backbones.NORMS:
    raise ValueError(f"model.norm={cfg['norm']!r}: expected one of {backbones.NORMS}")
  if cfg['dtype'] not in DTYPES:
    raise ValueError(f"model.dtype={cfg['dtype']!r}: expected one of {sorted(DTYPES)}")
  for field in ('coord_channels', 'victim_change'):
    if not isinstance(cfg[field], (bool, np.bool_)):
      raise ValueError(f"model.{field}={cfg[field]!r}: must be True or False")
  if not cfg['width'] > 0:
    raise ValueError(f"model.width={cfg['width']!r}: must be > 0")
  for field in ('prev_action_embed_dim', 'odometry_embed_dim'):
    v = cfg[field]
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
      raise ValueError(f'model.{field}={v!r}: must be an int >= 0 (0: no input)')
  for field in ('convlstm_features', 'convlstm_kernel', 'victim_embed_dim', 'head_hidden',
                'num_actions'):
    v = cfg[field]
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
      raise ValueError(f'model.{field}={v!r}: must be a positive int')
  if cfg['convlstm_kernel'] % 2 == 0:
    raise ValueError(f"model.convlstm_kernel={cfg['convlstm_kernel']!r}: must be odd ('SAME' padding)")
  if not 0.0 <= cfg['dropout'] < 1.0:
    raise ValueError(f"model.dropout={cfg['dropout']!r}: must be in [0, 1)")


class DroneActionNet(nn.Module):
  """CNN + ConvLSTM action classifier (seed paper, Sec. II.B). Fields mirror `default_model_config()`.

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
  learns to go on with what it flew (experiments/results.md, session 7).

  odometry (B, 6) float32 is the drone's velocity (m/s) and angular velocity (rad/s) in the
  heading frame at the last frame (`Env.odometry`, `dataset.odometry`): what its state
  estimator reports. Unlike the action flown last it is a measurement, the same in a
  recorded flight and in the policy's own. Used when `odometry_embed_dim > 0`; measured, it
  makes the model worse than the action input does: at rest at the start, it hovers
  (experiments/results.md, session 7).
  """

  backbone: str = 'small_cnn'
  width: float = 1.0
  feature_stride: int = 8
  coord_channels: bool = False
  norm: str = 'group'
  convlstm_features: int = 64
  convlstm_kernel: int = 3
  peepholes: bool = False
  forget_bias: float = 1.0
  victim_embed_dim: int = 32
  victim_change: bool = False
  prev_action_embed_dim: int = 0
  odometry_embed_dim: int = 0
  head_hidden: int = 128
  dropout: float = 0.1
  dtype: str = 'float32'
  num_actions: int = 9

  def __post_init__(self):
    validate_model_config({k: getattr(self, k) for k in default_model_config().keys()})
    super().__post_init__()

  def setup(self):
    cdtype = DTYPES[self.dtype]
    self.cnn = backbones.make_backbone(
        self.backbone, width=self.width, feature_stride=self.feature_stride, norm=self.norm,
        dtype=cdtype)
    self.convlstm = convlstm.ConvLSTM(
        features=self.convlstm_features, kernel_size=self.convlstm_kernel,
        peepholes=self.peepholes, forget_bias=self.forget_bias, dtype=cdtype)
    self.victim_embed = nn.Dense(self.victim_embed_dim, dtype=cdtype)
    if self.prev_action_embed_dim:
      self.prev_action_embed = nn.Embed(self.num_actions + 1, self.prev_action_embed_dim,
                                        dtype=cdtype)                   # row 0: none
    if self.odometry_embed_dim:
      self.odometry_embed = nn.Dense(self.odometry_embed_dim, dtype=cdtype)
    self.head_fc = nn.Dense(self.head_hidden, dtype=cdtype)
    self.head_out = nn.Dense(self.num_actions, dtype=cdtype)
    self.drop = nn.Dropout(self.dropout)

  def encode(self, frames: jax.Array) -> jax.Array:
    """Per-frame CNN: frames (N, H, W, 1) in [0, 1] -> features (N, H/s, W/s, C) float32."""
    if self.coord_channels:
      frames = with_coordinates(frames)
    return self.cnn(frames).astype(jnp.float32)

  def initial_carry(self, features_t: jax.Array) -> convlstm.Carry:
    """Zero ConvLSTM state for one frame of features (B, h, w, C)."""
    return self.convlstm.initial_carry(features_t)

  def lstm_step(self, carry: convlstm.Carry, features_t: jax.Array):
    """One ConvLSTM step on features (B, h, w, C) -> (carry', h' (B, h, w, F))."""
    return self.convlstm.step(carry, features_t)

  def readout(self, h_last: jax.Array, victim: jax.Array, prev_action: jax.Array | None = None,
              odometry: jax.Array | None = None, train: bool = False) -> jax.Array:
    """Last hidden state (B, h, w, F) + victim (B, T, 4) or (B, 4) metres + prev_action (B,)
    + odometry (B, 6) -> logits (B, K)."""
    pooled = jnp.mean(h_last, axis=(1, 2))
    emb = self.victim_embed(self.victim_input(victim) / VICTIM_SCALE_M)
    parts = [pooled.astype(emb.dtype), emb]
    if self.prev_action_embed_dim:
      if prev_action is None:
        prev_action = jnp.full(victim.shape[:1], -1, jnp.int32)
      index = jnp.clip(jnp.asarray(prev_action, jnp.int32) + 1, 0, self.num_actions)
      parts.append(self.prev_action_embed(index).astype(emb.dtype))
    if self.odometry_embed_dim:
      if odometry is None:
        raise ValueError('this model takes the drone\'s odometry (model.odometry_embed_dim > 0): '
                         'pass odometry (B, 6)')
      parts.append(self.odometry_embed(odometry.astype(jnp.float32) / ODOMETRY_SCALE).astype(emb.dtype))
    x = jnp.concatenate(parts, axis=-1)
    x = self.drop(x, deterministic=not train)
    x = nn.relu(self.head_fc(x))
    x = self.drop(x, deterministic=not train)
    return self.head_out(x).astype(jnp.float32)

  def victim_input(self, victim: jax.Array) -> jax.Array:
    """Victim vectors (B, T, 4) or (B, 4) -> what the model embeds: the last vector (B, 4),
    and with `victim_change` its change since the frame before as well (B, 8)."""
    victim = jnp.asarray(victim, jnp.float32)
    last = victim[:, -1] if victim.ndim == 3 else victim
    if not self.victim_change:
      return last
    if victim.ndim != 3 or victim.shape[1] < 2:
      raise ValueError(f'this model reads the victim vector\'s change (model.victim_change): pass '
                       f'the victim vectors of a window of >= 2 frames (B, T, 4), got shape '
                       f'{tuple(victim.shape)}')
    return jnp.concatenate([last, VICTIM_CHANGE_GAIN * (last - victim[:, -2])], axis=-1)

  def classify(self, features: jax.Array, victim: jax.Array, prev_action: jax.Array | None = None,
               odometry: jax.Array | None = None, train: bool = False) -> jax.Array:
    """Cached features (B, T, h, w, C) + victim (B, T, 4) or (B, 4) + prev_action (B,) +
    odometry (B, 6) -> logits (B, K) float32."""
    _, hs = self.convlstm(features)
    return self.readout(hs[:, -1], victim, prev_action, odometry, train)

  def __call__(self, depth: jax.Array, victim: jax.Array, prev_action: jax.Array | None = None,
               odometry: jax.Array | None = None, train: bool = False) -> jax.Array:
    """Depth (B, T, H, W, 1) in [0, 1] + victim (B, T, 4) or (B, 4) + prev_action (B,) +
    odometry (B, 6) -> logits (B, K) float32.

    Dropout (train=True, dropout > 0) needs `rngs={'dropout': key}`.
    """
    b, t = depth.shape[:2]
    feats = self.encode(depth.reshape((b * t,) + depth.shape[2:]))
    feats = feats.reshape((b, t) + feats.shape[1:])
    return self.classify(feats, victim, prev_action, odometry, train)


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


def build_model(cfg) -> DroneActionNet:
  """DroneActionNet from a `model` ConfigDict (or dict), validated."""
  cfg = dict(cfg)
  validate_model_config(cfg)
  return DroneActionNet(**cfg)


def normalize_depth(depth_mm, max_range_m: float):
  """uint16 depth in millimetres -> float32 in [0, 1] (1 = max range); 0 (no return) -> 1.0.

  NumPy in, NumPy out; JAX in, JAX out.
  """
  xp = np if isinstance(depth_mm, np.ndarray) else jnp
  d = depth_mm.astype(xp.float32) / (1000.0 * max_range_m)
  d = xp.where(depth_mm == 0, 1.0, d)
  return xp.clip(d, 0.0, 1.0).astype(xp.float32)


def normalize_victim(victim_m):
  """The internal scaling of a victim vector, for inspection: (dx, dy, dz, dist) metres /
  VICTIM_SCALE_M (a `victim_change` model embeds `victim_input(...)` / VICTIM_SCALE_M)."""
  return victim_m / VICTIM_SCALE_M


def count_params(params) -> int:
  """Total number of scalars in a params pytree."""
  return int(sum(np.prod(np.shape(x)) for x in jax.tree_util.tree_leaves(params)))
