"""Float32 matmuls at full precision for the simulator, renderer and expert.

On NVIDIA GPUs XLA runs float32 matrix products with TF32 (10-bit mantissa) unless told
otherwise. That is right for training the network and wrong for the data engine: a 25 m
geom position rounded to 1 cm, a 3x3 rotation off by 1e-3, and discrete choices in scene
sampling that flip between a vmapped and a single-world program. `full_precision` traces
a function under `jax.default_matmul_precision("highest")`, so the data engine computes
the same numbers on a CPU and a GPU. Its matrices are 3x3 and (pixels x candidates): the
cost is small.
"""

from __future__ import annotations

import functools

import jax


def full_precision(fn):
  """fn traced with every float32 matmul at HIGHEST precision (applies inside jit too)."""

  @functools.wraps(fn)
  def wrapped(*args, **kwargs):
    with jax.default_matmul_precision("highest"):
      return fn(*args, **kwargs)

  return wrapped
