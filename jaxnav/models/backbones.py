"""Per-frame depth CNN backbones: (N, H, W, 1) in [0, 1] -> spatial features (N, H/s, W/s, C)."""

import math
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

NORMS = ('group', 'none')


def make_divisible(v: float, divisor: int = 8) -> int:
  """Rounds a channel count to a multiple of `divisor`, never more than 10% below v (MobileNet rule)."""
  new_v = max(divisor, int(v + divisor / 2) // divisor * divisor)
  if new_v < 0.9 * v:
    new_v += divisor
  return new_v


def _norm(norm: str, channels: int, dtype: Any, name: str):
  """GroupNorm with up to 8 groups (a divisor of channels), or identity."""
  if norm == 'none':
    return lambda x: x
  return nn.GroupNorm(num_groups=math.gcd(channels, 8), dtype=dtype, name=name)


def _conv(features, kernel, stride, norm, dtype, name, groups=1):
  return nn.Conv(
      features,
      (kernel, kernel),
      strides=(stride, stride),
      padding='SAME',
      feature_group_count=groups,
      use_bias=(norm == 'none'),
      dtype=dtype,
      param_dtype=jnp.float32,
      name=name,
  )


class _Backbone(nn.Module):
  """Fields every backbone takes: channel multiplier, output stride (8 or 16), norm, compute dtype."""

  width: float = 1.0
  feature_stride: int = 8
  norm: str = 'group'
  dtype: Any = jnp.float32


class SmallCNN(_Backbone):
  """Plain strided 3x3 conv stack, fast on a CPU.

  Stride 8: 16-32-64 channels (x width), each conv stride 2; stride 16 adds a fourth
  stride-2 conv at 64; then one stride-1 3x3 conv at the last width. ReLU after norm.
  """

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    chans = (16, 32, 64) if self.feature_stride == 8 else (16, 32, 64, 64)
    chans = [make_divisible(c * self.width) for c in chans]
    x = x.astype(self.dtype)
    for k, c in enumerate(chans):
      x = _conv(c, 3, 2, self.norm, self.dtype, f'conv{k}')(x)
      x = nn.relu(_norm(self.norm, c, self.dtype, f'norm{k}')(x))
    c = chans[-1]
    x = _conv(c, 3, 1, self.norm, self.dtype, 'conv_out')(x)
    return nn.relu(_norm(self.norm, c, self.dtype, 'norm_out')(x))


class SqueezeExcite(nn.Module):
  """Channel attention: global pool -> ReLU bottleneck (C/4) -> hard-sigmoid gate."""

  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    c = x.shape[-1]
    s = jnp.mean(x, axis=(1, 2), keepdims=True)
    s = nn.relu(nn.Dense(make_divisible(c / 4), dtype=self.dtype, name='reduce')(s))
    s = jax.nn.hard_sigmoid(nn.Dense(c, dtype=self.dtype, name='expand')(s))
    return x * s


class InvertedResidual(nn.Module):
  """MobileNetV3 bneck: 1x1 expand -> kxk depthwise -> [SE] -> 1x1 linear project, residual if shapes match."""

  expand: int
  out: int
  kernel: int
  stride: int
  use_se: bool
  activation: str  # 'relu' | 'hswish'
  norm: str = 'group'
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    act = nn.relu if self.activation == 'relu' else jax.nn.hard_swish
    inp = x
    if self.expand != x.shape[-1]:
      x = _conv(self.expand, 1, 1, self.norm, self.dtype, 'expand')(x)
      x = act(_norm(self.norm, self.expand, self.dtype, 'expand_norm')(x))
    x = _conv(self.expand, self.kernel, self.stride, self.norm, self.dtype, 'depthwise',
              groups=self.expand)(x)
    x = act(_norm(self.norm, self.expand, self.dtype, 'depthwise_norm')(x))
    if self.use_se:
      x = SqueezeExcite(dtype=self.dtype, name='se')(x)
    x = _conv(self.out, 1, 1, self.norm, self.dtype, 'project')(x)
    x = _norm(self.norm, self.out, self.dtype, 'project_norm')(x)
    if self.stride == 1 and inp.shape[-1] == self.out:
      x = x + inp
    return x


# MobileNetV3-Small bneck table (Howard et al. 2019, Table 2):
# (kernel, expansion, out, SE, activation, stride); output stride after each row in the comment.
MOBILENET_V3_SMALL = (
    (3, 16, 16, True, 'relu', 2),     # /4
    (3, 72, 24, False, 'relu', 2),    # /8
    (3, 88, 24, False, 'relu', 1),    # /8  <- stride-8 tap
    (5, 96, 40, True, 'hswish', 2),   # /16
    (5, 240, 40, True, 'hswish', 1),
    (5, 240, 40, True, 'hswish', 1),
    (5, 120, 48, True, 'hswish', 1),
    (5, 144, 48, True, 'hswish', 1),  # /16 <- stride-16 tap
    (5, 288, 96, True, 'hswish', 2),  # /32 (never used: the ConvLSTM needs a spatial map)
    (5, 576, 96, True, 'hswish', 1),
    (5, 576, 96, True, 'hswish', 1),
)
_TAP_ROWS = {8: 3, 16: 8}  # number of bneck rows to run for each output stride


class MobileNetV3Small(_Backbone):
  """MobileNetV3-Small for 1-channel depth, tapped at output stride 8 (24 ch) or 16 (48 ch), x width.

  Stem 3x3/2 conv (16, hard-swish) then the bneck rows above up to the tap; the
  /32 rows and the 1x1 576 conv + pooling classifier of the original are dropped.
  """

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    x = x.astype(self.dtype)
    stem = make_divisible(16 * self.width)
    x = _conv(stem, 3, 2, self.norm, self.dtype, 'stem')(x)
    x = jax.nn.hard_swish(_norm(self.norm, stem, self.dtype, 'stem_norm')(x))
    for k, (kernel, exp, out, se, act, stride) in enumerate(
        MOBILENET_V3_SMALL[:_TAP_ROWS[self.feature_stride]]):
      x = InvertedResidual(
          expand=make_divisible(exp * self.width),
          out=make_divisible(out * self.width),
          kernel=kernel,
          stride=stride,
          use_se=se,
          activation=act,
          norm=self.norm,
          dtype=self.dtype,
          name=f'block{k}',
      )(x)
    return x


BACKBONES = {'small_cnn': SmallCNN, 'mobilenet_v3_small': MobileNetV3Small}


def make_backbone(name: str, **kwargs) -> nn.Module:
  """Backbone by config name ('small_cnn' | 'mobilenet_v3_small')."""
  if name not in BACKBONES:
    raise ValueError(f'model.backbone={name!r}: expected one of {sorted(BACKBONES)}')
  return BACKBONES[name](**kwargs)
