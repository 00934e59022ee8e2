"""Birds: constant-speed flyers whose heading and climb rate follow Ornstein-Uhlenbeck noise.

Paths are smooth but unpredictable beyond a short horizon; birds that leave the site
or their height band are steered back.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav import transforms as tf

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


def predict(b: Birds, times: jnp.ndarray, turning: bool = True, pieces: int = 8) -> jnp.ndarray:
  """(N, B, 3) expected bird positions at times (N,) s from now.

  turning=False: straight on at the current velocity. turning=True: the mean path of the
  dynamics above, in which the turn rate and the climb rate decay toward 0 with
  `TURN_TIME_S` (tau): after s seconds the heading has turned by w tau (1 - exp(-s / tau))
  and the height changed by c tau (1 - exp(-s / tau)). The horizontal path is summed over
  `pieces` equal pieces, each a circular arc (a chord of length v ds sinc(dh / 2) at its mid
  heading; exact for a constant turn rate). Turns back into the site or the height band
  are not foreseen.
  """
  t = times[:, None]                                              # (N, 1)
  if not turning:
    return b.pos[None] + t[..., None] * b.velocity[None]

  def turned(s):                                                  # (N, 1, ...) -> heading change
    return TURN_TIME_S * (1.0 - jnp.exp(-s / TURN_TIME_S))

  edges = t[..., None] * jnp.linspace(0.0, 1.0, pieces + 1)       # (N, 1, P+1)
  h = b.heading[None, :, None] + b.turn_rate[None, :, None] * turned(edges)   # (N, B, P+1)
  dh = h[..., 1:] - h[..., :-1]
  chord = b.speed[None, :, None] * (t[..., None] / pieces) * jnp.sinc(dh / (2 * jnp.pi))
  mid = (h[..., 1:] + h[..., :-1]) / 2
  step = jnp.stack([jnp.sum(chord * jnp.cos(mid), -1), jnp.sum(chord * jnp.sin(mid), -1),
                    b.climb[None] * turned(t)], -1)
  return b.pos[None] + step


def noise_for_steps(key: jax.Array, num_steps: int, num_birds: int) -> jnp.ndarray:
  return jax.random.normal(key, (num_steps, num_birds, 2))
