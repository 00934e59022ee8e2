"""Birds: constant-speed flyers whose heading and climb rate follow Ornstein-Uhlenbeck noise.

Paths are smooth but unpredictable beyond a short horizon; birds that leave the site
or their height band are steered back.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav.sim import transforms as tf

TURN_TIME_S = 1.0     # correlation time of the heading rate
CLIMB_STD_MPS = 0.6   # stationary std of the climb rate
RETURN_GAIN = 2.0     # 1/s, heading correction when outside the site


@struct.dataclass
class Birds:
  pos: jnp.ndarray        # (B, 3) m
  heading: jnp.ndarray    # (B,) rad
  speed: jnp.ndarray      # (B,) m/s, constant per bird
  turn_rate: jnp.ndarray  # (B,) rad/s
  climb: jnp.ndarray      # (B,) m/s
  radius: jnp.ndarray     # (B,) m

  @property
  def velocity(self) -> jnp.ndarray:
    return jnp.stack([self.speed * jnp.cos(self.heading), self.speed * jnp.sin(self.heading),
                      self.climb], -1)


def init(pos, heading, speed, radius) -> Birds:
  z = jnp.zeros_like(heading)
  return Birds(pos=pos, heading=heading, speed=speed, turn_rate=z, climb=z, radius=radius)


def step(b: Birds, noise: jnp.ndarray, dt: float, scene_cfg) -> Birds:
  """Advances all birds by dt. noise: (B, 2) standard normals."""
  turn_std = math.radians(scene_cfg.bird_turn_rate_dps)
  decay = math.exp(-dt / TURN_TIME_S)
  scale = math.sqrt(1 - decay * decay)
  turn = decay * b.turn_rate + scale * turn_std * noise[:, 0]
  climb = decay * b.climb + scale * CLIMB_STD_MPS * noise[:, 1]

  half = scene_cfg.area_m / 2
  outside = jnp.any(jnp.abs(b.pos[:, :2]) > half, axis=-1)
  home = jnp.arctan2(-b.pos[:, 1], -b.pos[:, 0])
  turn = jnp.where(outside, RETURN_GAIN * tf.wrap_angle(home - b.heading), turn)
  lo, hi = scene_cfg.bird_height_m
  climb = jnp.where(b.pos[:, 2] < lo, jnp.abs(climb), climb)
  climb = jnp.where(b.pos[:, 2] > hi, -jnp.abs(climb), climb)

  heading = tf.wrap_angle(b.heading + turn * dt)
  b = b.replace(heading=heading, turn_rate=turn, climb=climb)
  return b.replace(pos=b.pos + b.velocity * dt)


def noise_for_steps(key: jax.Array, num_steps: int, num_birds: int) -> jnp.ndarray:
  return jax.random.normal(key, (num_steps, num_birds, 2))
