"""Procedural sampling of a disaster scene from a jax.random key (placements, sizes, birds, victims)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav.scene.layout import VICTIM_RADIUS_M, SceneLayout
from jaxnav import transforms as tf

BIRD_RADIUS_M = (0.15, 0.3)   # a bird's sphere, ~ U(min, max)


@struct.dataclass
class SceneParams:
  """Everything random about one world. Static obstacles are world-body geoms."""

  geom_pos: jnp.ndarray       # (S, 3) static obstacle centres, metres
  geom_quat: jnp.ndarray      # (S, 4) wxyz
  geom_size: jnp.ndarray      # (S, 3) MuJoCo size convention per type
  start_pos: jnp.ndarray      # (3,) drone start
  start_yaw: jnp.ndarray      # () rad
  victims: jnp.ndarray        # (V, 3) victim positions (on the ground or on debris), visited in order
  bird_pos: jnp.ndarray       # (B, 3) initial bird positions
  bird_heading: jnp.ndarray   # (B,) rad
  bird_speed: jnp.ndarray     # (B,) m/s
  bird_radius: jnp.ndarray    # (B,) m


class _Pool:
  """Slices one big uniform draw: one threefry call compiles ~20x faster than dozens."""

  def __init__(self, key, size: int):
    self._u = jax.random.uniform(key, (size,))
    self._used = 0

  def __call__(self, shape, lo=0.0, hi=1.0):
    shape = tuple(shape) if isinstance(shape, (tuple, list)) else (shape,)
    n = 1
    for d in shape:
      n *= d
    if self._used + n > self._u.shape[0]:
      raise RuntimeError("random pool exhausted; enlarge its size")
    u = self._u[self._used:self._used + n].reshape(shape)
    self._used += n
    return lo + (hi - lo) * u


def _yaw_quat(yaw):
  return tf.quat_from_axis_angle(jnp.array([0.0, 0.0, 1.0]), yaw)


def _random_quat(u, n):
  """Uniform random rotations (Shoemake), from a _Pool."""
  u1, u2, u3 = u((3, n))
  a, b = jnp.sqrt(1 - u1), jnp.sqrt(u1)
  return jnp.stack([a * jnp.sin(2 * jnp.pi * u2), a * jnp.cos(2 * jnp.pi * u2),
                    b * jnp.sin(2 * jnp.pi * u3), b * jnp.cos(2 * jnp.pi * u3)], -1)


def _tilt_quat(yaw, tilt_axis_angle, tilt):
  """Rotation: tilt by `tilt` about the horizontal axis at `tilt_axis_angle`, then yaw."""
  axis = jnp.stack([jnp.cos(tilt_axis_angle), jnp.sin(tilt_axis_angle),
                    jnp.zeros_like(tilt)], -1)
  q_tilt = jax.vmap(tf.quat_from_axis_angle)(axis, tilt)
  return jax.vmap(tf.quat_mul)(q_tilt, jax.vmap(_yaw_quat)(yaw))


def _pick_inside(u, origin, dist_range, half_extent, tries=16):
  """A point at a random bearing and distance from origin that lies inside the square."""
  bearing = u((tries,), 0.0, 2 * jnp.pi)
  dist = u((tries,), *dist_range)
  pts = origin[None, :2] + dist[:, None] * jnp.stack([jnp.cos(bearing), jnp.sin(bearing)], -1)
  inside = jnp.all(jnp.abs(pts) <= half_extent, axis=-1)
  first = jnp.argmax(inside)  # first try that fits, else try 0 clipped into the square
  return jnp.clip(pts[first], -half_extent, half_extent)


def _push_out(xy, radius, keep_points, keepout):
  """Moves objects radially out of the free circle around each keep point."""
  for k in range(keep_points.shape[0]):
    d = xy - keep_points[k]
    n = jnp.linalg.norm(d, axis=-1, keepdims=True)
    need = keepout + radius[:, None]
    safe_dir = jnp.where(n > 1e-6, d / jnp.maximum(n, 1e-6), jnp.array([1.0, 0.0]))
    xy = jnp.where(n < need, keep_points[k] + safe_dir * need, xy)
  return xy


def sample_scene(key: jax.Array, layout: SceneLayout, scene_cfg, sim_cfg) -> SceneParams:
  """Samples one world. Pure; vmap over keys for a batch of worlds."""
  half = scene_cfg.area_m / 2
  u = _Pool(key, 16 * (layout.num_static + layout.num_birds) + 40 * layout.num_victims + 16)
  n = dict(layout.counts)

  # Drone start and the chain of victims, each out of camera range of the previous point.
  start_xy = u((2,), -0.6 * half, 0.6 * half)
  start_z = u((), *sim_cfg.start_height_m)
  start_yaw = u((), -jnp.pi, jnp.pi)
  victims, prev = [], start_xy
  for _ in range(layout.num_victims):
    prev = _pick_inside(u, prev, scene_cfg.victim_distance_m, half - 2.0)
    victims.append(prev)
  victims_xy = jnp.stack(victims)
  heights = u((layout.num_victims, 1), *scene_cfg.victim_height_m)
  victims = jnp.concatenate([victims_xy, VICTIM_RADIUS_M + heights], -1)
  keep = jnp.concatenate([start_xy[None], victims_xy], 0)

  pos, quat, size = [], [], []

  def place(count, footprint):
    xy = u((count, 2), -half, half)
    return _push_out(xy, footprint, keep, scene_cfg.keepout_m)

  # Standing trees: trunk capsule (radius 0.12-0.35 m, height 6-10 m), some tilted 10-35 deg.
  nt = n["trunk"]
  r = u((nt,), 0.12, 0.35)
  height = u((nt,), 6.0, 10.0)
  base = place(nt, r + 0.5)
  tilted = u((nt,)) < scene_cfg.tilted_tree_fraction
  tilt = jnp.where(tilted, jnp.deg2rad(u((nt,), 10.0, 35.0)), 0.0)
  q = _tilt_quat(u((nt,), -jnp.pi, jnp.pi),
                 u((nt,), -jnp.pi, jnp.pi), tilt)
  axis = jax.vmap(tf.quat_to_mat)(q)[:, :, 2]
  base3 = jnp.concatenate([base, jnp.zeros((nt, 1))], -1)
  centre = base3 + axis * (height / 2)[:, None]
  pos.append(centre); quat.append(q)
  size.append(jnp.stack([r, height / 2 - r, jnp.zeros_like(r)], -1))
  # Canopy ellipsoid at the top of each trunk: radii 1.5-3 m horizontal, 1-2 m vertical.
  top = base3 + axis * height[:, None]
  radii = jnp.stack([u((nt,), 1.5, 3.0), u((nt,), 1.5, 3.0),
                     u((nt,), 1.0, 2.0)], -1)
  pos.append(top); quat.append(jax.vmap(_yaw_quat)(u((nt,), -jnp.pi, jnp.pi)))
  size.append(radii)

  # Fallen trees: horizontal capsules on the ground, radius 0.15-0.4 m, half length 1.5-4 m.
  nf = n["fallen"]
  r = u((nf,), 0.15, 0.4)
  hl = u((nf,), 1.5, 4.0)
  xy = place(nf, hl + r)
  q = _tilt_quat(u((nf,), -jnp.pi, jnp.pi), jnp.zeros((nf,)),
                 jnp.full((nf,), jnp.pi / 2))
  pos.append(jnp.concatenate([xy, r[:, None]], -1)); quat.append(q)
  size.append(jnp.stack([r, hl, jnp.zeros_like(r)], -1))

  # Boulders as boxes (half extents 0.2-1.0 m), partly buried, tilted up to 20 deg.
  nb = n["rock_box"]
  he = u((nb, 3), 0.2, 1.0)
  xy = place(nb, jnp.linalg.norm(he[:, :2], axis=-1))
  q = _tilt_quat(u((nb,), -jnp.pi, jnp.pi),
                 u((nb,), -jnp.pi, jnp.pi),
                 jnp.deg2rad(u((nb,), 0.0, 20.0)))
  pos.append(jnp.concatenate([xy, 0.6 * he[:, 2:]], -1)); quat.append(q); size.append(he)

  # Round rocks as ellipsoids (radii 0.3-1.2 m), half buried.
  nr = n["rock_round"]
  radii = u((nr, 3), 0.3, 1.2)
  xy = place(nr, jnp.max(radii[:, :2], axis=-1))
  pos.append(jnp.concatenate([xy, 0.5 * radii[:, 2:]], -1))
  quat.append(jax.vmap(_yaw_quat)(u((nr,), -jnp.pi, jnp.pi))); size.append(radii)

  # Rubble: boxes of any orientation, slabs and beams up to 1.2 m long.
  nu = n["rubble"]
  he = jnp.stack([u((nu,), 0.1, 0.6), u((nu,), 0.1, 0.6),
                  u((nu,), 0.05, 0.3)], -1)
  xy = place(nu, jnp.linalg.norm(he, axis=-1))
  pos.append(jnp.concatenate([xy, u((nu, 1), 0.0, 0.4)], -1))
  quat.append(_random_quat(u, nu)); size.append(he)

  # Bushes: spheres of radius 0.3-1.0 m sitting on the ground.
  ns = n["bush"]
  r = u((ns,), 0.3, 1.0)
  xy = place(ns, r)
  pos.append(jnp.concatenate([xy, 0.6 * r[:, None]], -1)); quat.append(jnp.tile(
      jnp.array([1.0, 0, 0, 0]), (ns, 1)))
  size.append(jnp.stack([r, jnp.zeros_like(r), jnp.zeros_like(r)], -1))

  # Foliage: hanging branches as ellipsoids (radii 0.3-1.2 m) at 1-4 m, any orientation.
  nl = n["foliage"]
  radii = u((nl, 3), 0.3, 1.2)
  xy = place(nl, jnp.max(radii, axis=-1))
  pos.append(jnp.concatenate([xy, u((nl, 1), 1.0, 4.0)], -1))
  quat.append(_random_quat(u, nl)); size.append(radii)

  # Birds: random start, heading and speed; a fraction launched across the path to victim 0.
  nbird = layout.num_birds
  bird_xy = u((nbird, 2), -half, half)
  bird_heading = u((nbird,), -jnp.pi, jnp.pi)
  path = victims_xy[0] - start_xy
  path_dir = path / jnp.maximum(jnp.linalg.norm(path), 1e-6)
  normal = jnp.array([-path_dir[1], path_dir[0]])
  along = u((nbird,), 0.2, 0.8)[:, None] * path
  side = jnp.where(u((nbird,)) < 0.5, -1.0, 1.0)
  offset = u((nbird,), 6.0, 15.0) * side
  cross_xy = start_xy + along + offset[:, None] * normal
  cross_heading = jnp.arctan2(-side * normal[1], -side * normal[0])
  crossing = jnp.arange(nbird) < jnp.round(scene_cfg.bird_crossing_fraction * nbird)
  bird_xy = jnp.where(crossing[:, None], cross_xy, bird_xy)
  bird_heading = jnp.where(crossing, cross_heading, bird_heading)
  bird_z = u((nbird, 1), *scene_cfg.bird_height_m)
  bird_speed = u((nbird,), *scene_cfg.bird_speed_mps)   # the draw order fixes every scene: keep it
  bird_radius = u((nbird,), *BIRD_RADIUS_M)
  if scene_cfg.birds_keep_out:   # else a bird may start inside the drone (1 of 400 episodes did)
    bird_xy = _push_out(bird_xy, bird_radius, start_xy[None], scene_cfg.keepout_m)

  return SceneParams(
      geom_pos=jnp.concatenate(pos, 0),
      geom_quat=jnp.concatenate(quat, 0),
      geom_size=jnp.concatenate(size, 0),
      start_pos=jnp.concatenate([start_xy, start_z[None]]),
      start_yaw=start_yaw,
      victims=victims,
      bird_pos=jnp.concatenate([bird_xy, bird_z], -1),
      bird_heading=bird_heading,
      bird_speed=bird_speed,
      bird_radius=bird_radius,
  )

