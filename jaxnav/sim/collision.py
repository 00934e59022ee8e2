"""Analytic clearance from points to the scene's primitives (the sim's collision test).

MJX lacks several primitive pairs (ellipsoid-box, ...), so the drone never enters
MJX's collision pipeline: it is a sphere of `collision_radius_m`, and every physics
step checks its centre's signed distance to every obstacle, bird and the ground.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxnav.scene.geometry import Primitives

BIG = 1e6


def _min_or_big(d):
  return jnp.min(d, axis=-1) if d.shape[-1] else jnp.full(d.shape[:-1], BIG)


# Every (N, M) pair below is computed one coordinate at a time: (N, M) arrays, no (N, M, 3)
# difference reduced over its last axis. XLA on the CPU fuses the former into one pass and
# not the latter (3.7x faster expert scores, 2x faster physics steps on the CPU default; the
# distances move by at most an ulp or two).


def _pairs(points, pos):
  """(N, 3) points, (M, 3) centres -> three (N, M) coordinate differences."""
  return [points[:, None, i] - pos[None, :, i] for i in range(3)]


def _norm(x, y, z):
  return jnp.sqrt(x * x + y * y + z * z)


def distance(a, b):
  """|a - b| over the last axis (3), a and b broadcast against each other: one coordinate at
  a time, as every distance here."""
  return _norm(*(a[..., i] - b[..., i] for i in range(3)))


def _local(w, mat):
  """The differences `w` (three (N, M)) in the frames of (M, 3, 3) rotations (world -> local)."""
  return [w[0] * mat[None, :, 0, j] + w[1] * mat[None, :, 1, j] + w[2] * mat[None, :, 2, j]
          for j in range(3)]


def sphere_distance(points, pos, radius):
  """(N,) points x (M,) spheres -> (N,) smallest signed distance."""
  return _min_or_big(distance(points[:, None], pos[None]) - radius[None])


def capsule_distance(points, pos, mat, radius, half_length):
  w = _pairs(points, pos)
  axis = [mat[None, :, i, 2] for i in range(3)]            # the local z axis, (1, M) each
  s = jnp.clip(w[0] * axis[0] + w[1] * axis[1] + w[2] * axis[2],
               -half_length[None], half_length[None])
  return _min_or_big(_norm(*(w[i] - s * axis[i] for i in range(3))) - radius[None])


def box_distance(points, pos, mat, half):
  q = [jnp.abs(x) - half[None, :, j] for j, x in enumerate(_local(_pairs(points, pos), mat))]
  outside = _norm(*(jnp.maximum(x, 0.0) for x in q))
  inside = jnp.minimum(jnp.maximum(jnp.maximum(q[0], q[1]), q[2]), 0.0)
  return _min_or_big(outside + inside)


def ellipsoid_distance(points, pos, mat, radii):
  """Signed distance, first-order accurate near the surface (exact for spheres)."""
  local = _local(_pairs(points, pos), mat)
  r = [radii[None, :, j] for j in range(3)]
  k0 = _norm(*(local[j] / r[j] for j in range(3)))
  k1 = _norm(*(local[j] / (r[j] ** 2) for j in range(3)))
  outside = k0 * (k0 - 1.0) / jnp.maximum(k1, 1e-9)
  inside = (k0 - 1.0) * jnp.min(radii, axis=-1)[None]   # the formula degenerates at the centre
  return _min_or_big(jnp.where(k0 < 1.0, inside, outside))


def obstacle_clearance(prims: Primitives, points: jnp.ndarray) -> jnp.ndarray:
  """(N, 3) points -> (N,) signed distance to the nearest obstacle, ground included."""
  d = jnp.minimum(sphere_distance(points, prims.sphere_pos, prims.sphere_radius),
                  capsule_distance(points, prims.capsule_pos, prims.capsule_mat,
                                   prims.capsule_radius, prims.capsule_half_length))
  d = jnp.minimum(d, box_distance(points, prims.box_pos, prims.box_mat, prims.box_half))
  d = jnp.minimum(d, ellipsoid_distance(points, prims.ellipsoid_pos, prims.ellipsoid_mat,
                                        prims.ellipsoid_radii))
  return jnp.minimum(d, points[:, 2] - prims.ground_z)


def bounding_radius(prims: Primitives) -> dict[str, jnp.ndarray]:
  return dict(sphere=prims.sphere_radius,
              capsule=prims.capsule_radius + prims.capsule_half_length,
              box=jnp.linalg.norm(prims.box_half, axis=-1),
              ellipsoid=jnp.max(prims.ellipsoid_radii, axis=-1))


def nearest(prims: Primitives, point: jnp.ndarray, k: tuple[int, int, int, int]) -> Primitives:
  """The k nearest primitives of each type (sphere, ellipsoid, capsule, box) to a point.

  "Nearest" by bounding-sphere surface distance, so no primitive closer than the
  k-th one is dropped. Static shapes: k is clipped to each group's size.
  """
  rb = bounding_radius(prims)

  def pick(pos, radius, kk, *fields):
    kk = min(kk, pos.shape[0])
    gap = jnp.linalg.norm(pos - point, axis=-1) - radius
    _, idx = jax.lax.top_k(-gap, kk)
    return tuple(f[idx] for f in (pos,) + fields)

  sp, sr = pick(prims.sphere_pos, rb["sphere"], k[0], prims.sphere_radius)
  ep, em, er = pick(prims.ellipsoid_pos, rb["ellipsoid"], k[1], prims.ellipsoid_mat,
                    prims.ellipsoid_radii)
  cp, cm, cr, ch = pick(prims.capsule_pos, rb["capsule"], k[2], prims.capsule_mat,
                        prims.capsule_radius, prims.capsule_half_length)
  bp, bm, bh = pick(prims.box_pos, rb["box"], k[3], prims.box_mat, prims.box_half)
  return Primitives(sp, sr, ep, em, er, cp, cm, cr, ch, bp, bm, bh, prims.ground_z)
