"""Hand-written ConvLSTM (Shi et al. 2015) with optional peepholes, scanned over time."""

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

# carry = (c, h), each (B, h, w, features) float32; state stays float32 under bf16 compute.
Carry = tuple[jax.Array, jax.Array]


def zero_carry(batch_size: int, height: int, width: int, features: int) -> Carry:
  """Zero (c, h) state for a sequence start."""
  shape = (batch_size, height, width, features)
  return jnp.zeros(shape, jnp.float32), jnp.zeros(shape, jnp.float32)


class ConvLSTMCell(nn.Module):
  """One ConvLSTM step: gates from one conv over concat[x, h].

    i = sig(Wxi*x + Whi*h + Wci.c + bi)
    f = sig(Wxf*x + Whf*h + Wcf.c + bf + forget_bias)
    g = Wxg*x + Whg*h + bg
    c' = f.c + i.tanh(g)
    o = sig(Wxo*x + Who*h + Wco.c' + bo)
    h' = o.tanh(c')

  `*` is a 'SAME' convolution, `.` elementwise; peephole weights W_c* have shape
  (h, w, features) (per channel and position, as in Shi et al.), so a model with
  peepholes is tied to the feature-map size it was initialised at.
  """

  features: int
  kernel_size: int = 3
  peepholes: bool = False
  forget_bias: float = 1.0
  dtype: Any = jnp.float32  # compute dtype of the gate convolution

  @nn.compact
  def __call__(self, carry: Carry, x: jax.Array) -> tuple[Carry, jax.Array]:
    c, h = carry
    xh = jnp.concatenate([x.astype(self.dtype), h.astype(self.dtype)], axis=-1)
    gates = nn.Conv(
        4 * self.features,
        (self.kernel_size, self.kernel_size),
        padding='SAME',
        dtype=self.dtype,
        param_dtype=jnp.float32,
        name='gates',
    )(xh).astype(jnp.float32)
    gi, gf, gg, go = jnp.split(gates, 4, axis=-1)
    gf = gf + self.forget_bias
    if self.peepholes:
      pshape = c.shape[1:]  # (h, w, features)
      w_ci = self.param('w_ci', nn.initializers.zeros, pshape, jnp.float32)
      w_cf = self.param('w_cf', nn.initializers.zeros, pshape, jnp.float32)
      w_co = self.param('w_co', nn.initializers.zeros, pshape, jnp.float32)
      gi = gi + w_ci * c
      gf = gf + w_cf * c
    i = jax.nn.sigmoid(gi)
    f = jax.nn.sigmoid(gf)
    new_c = f * c + i * jnp.tanh(gg)
    if self.peepholes:
      go = go + w_co * new_c
    o = jax.nn.sigmoid(go)
    new_h = o * jnp.tanh(new_c)
    return (new_c, new_h), new_h


def _scan_body(cell: ConvLSTMCell, carry: Carry, x: jax.Array):
  return cell(carry, x)


class ConvLSTM(nn.Module):
  """ConvLSTM over a (B, T, h, w, C) sequence; `step` runs one frame with the same params."""

  features: int
  kernel_size: int = 3
  peepholes: bool = False
  forget_bias: float = 1.0
  dtype: Any = jnp.float32

  def setup(self):
    self.cell = ConvLSTMCell(
        features=self.features,
        kernel_size=self.kernel_size,
        peepholes=self.peepholes,
        forget_bias=self.forget_bias,
        dtype=self.dtype,
    )

  def initial_carry(self, x_t: jax.Array) -> Carry:
    """Zero state matching one frame of features x_t (B, h, w, C)."""
    b, hh, ww, _ = x_t.shape
    return zero_carry(b, hh, ww, self.features)

  def step(self, carry: Carry, x_t: jax.Array) -> tuple[Carry, jax.Array]:
    """One time step: (carry, x_t (B, h, w, C)) -> (carry', h' (B, h, w, features))."""
    return self.cell(carry, x_t)

  def __call__(self, xs: jax.Array, carry: Carry | None = None) -> tuple[Carry, jax.Array]:
    """Runs over axis 1 of xs (B, T, h, w, C); returns (final carry, hs (B, T, h, w, features))."""
    if carry is None:
      carry = self.initial_carry(xs[:, 0])
    scan = nn.scan(
        _scan_body,
        variable_broadcast='params',
        split_rngs={'params': False},
        in_axes=1,
        out_axes=1,
    )
    return scan(self.cell, carry, xs)
