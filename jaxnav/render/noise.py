"""A depth-sensor model: what a real stereo or time-of-flight camera makes of the ideal z-depth.

The renderer's depth is perfect. A real sensor (`sensor.model`):

- "stereo" (RealSense D4xx, ZED): the depth error grows with the square of the distance,
  std = `sensor.std_at_1m_m` * z**2 (disparity error over the baseline), and depth is
  quantised in disparity, so its steps grow with z**2 as well;
- "tof" (Azure Kinect, iPhone LiDAR): the error grows linearly, std = `std_at_1m_m` * z;
- both lose returns where the depth jumps (edge "flying pixels" are dropped: a pixel whose
  3x3 neighbourhood spans more than `sensor.edge_jump_m` is lost with probability
  `sensor.edge_dropout`) and on far surfaces (a return beyond half the range is lost with a
  probability that rises linearly to `sensor.far_dropout` at `camera.max_range_m`).

A lost return reads as 0 (no return), the dataset's convention. `corrupt` is pure: the same
key gives the same noise, so noisy data, training and flights stay reproducible.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxnav.render import raycast


def _neighbourhood_span(depth: jax.Array) -> jax.Array:
  """Max minus min of each pixel's 3x3 neighbourhood (edges padded by replication)."""
  pad = [(0, 0)] * (depth.ndim - 2) + [(1, 1), (1, 1)]
  d = jnp.pad(depth, pad, mode="edge")
  h, w = depth.shape[-2:]
  windows = jnp.stack([d[..., i:i + h, j:j + w] for i in range(3) for j in range(3)])
  return windows.max(0) - windows.min(0)


def corrupt(key: jax.Array, depth_m: jax.Array, sensor_cfg, max_range_m: float) -> jax.Array:
  """depth_m (..., H, W) metres (0: no return) as the configured sensor would report it."""
  if sensor_cfg.model == "none":
    return depth_m
  k_noise, k_edge, k_far = jax.random.split(key, 3)
  z = jnp.asarray(depth_m, jnp.float32)
  valid = z > 0
  power = 2.0 if sensor_cfg.model == "stereo" else 1.0
  std = sensor_cfg.std_at_1m_m * z ** power
  noisy = z + std * jax.random.normal(k_noise, z.shape)
  if sensor_cfg.quantum_at_1m_m > 0:           # steps of the disparity (stereo) or phase (tof)
    step = sensor_cfg.quantum_at_1m_m * jnp.maximum(z, 1e-3) ** power
    noisy = jnp.round(noisy / step) * step
  span = _neighbourhood_span(jnp.where(valid, z, max_range_m))
  edge = (span > sensor_cfg.edge_jump_m) & (jax.random.uniform(k_edge, z.shape)
                                            < sensor_cfg.edge_dropout)
  p_far = sensor_cfg.far_dropout * jnp.clip(2.0 * z / max_range_m - 1.0, 0.0, 1.0)
  far = jax.random.uniform(k_far, z.shape) < p_far
  keep = valid & ~edge & ~far & (noisy > 0) & (noisy <= max_range_m)
  return jnp.where(keep, noisy, 0.0)


def corrupt_mm(key: jax.Array, depth_mm: jax.Array, sensor_cfg, max_range_m: float) -> jax.Array:
  """`corrupt` on uint16 millimetres (the stored frames), back to uint16 millimetres."""
  if sensor_cfg.model == "none":
    return depth_mm
  return raycast.depth_to_mm(corrupt(key, raycast.mm_to_depth(depth_mm), sensor_cfg, max_range_m))
