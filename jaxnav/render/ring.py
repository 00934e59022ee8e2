"""A ring of range cameras around the drone: how far it is free forward, left, backward, right.

A forward depth camera of 60 degrees shows nothing beside or behind the drone, and a pilot
that strafes or backs off flies into what it never saw (experiments/results.md, "Closed
loop", which way the pilots move into the scenery). Small drones carry a few range sensors
for exactly this (a multi-ranger deck of time-of-flight sensors facing forward, left, back
and right). The ring here is four low-resolution z-depth views of 90 degrees both ways,
turned about the vertical from the depth camera's pose, so together they see all round; its
returns become points, and `render.memory.clearance` of them is how far the drone could fly
level each way before the rules' tube (its collision radius and the expert's free margin)
meets one. The clearance is the ring's whole output: four numbers per frame, or with
`camera.ring_directions` 8 or 16 the headings between too (a bird closing in diagonally
meets none of the four tubes), stored in a dataset beside the frame, read by the rules in
its four headings (no step back or sideways detour into nearer scenery) and embedded by a
model as the memory's clearance is.

Pure functions of arrays; `Camera.observe` calls `observe` when `camera.ring_pixels > 0`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.render import memory, raycast

DIRECTIONS = 4   # forward, left, backward, right: render.memory's headings, counterclockwise
# culled geoms kept per view and type (sphere, ellipsoid, capsule, box): with 24 capsules
# shared with the camera, 0.02-0.07% of the default's flight frames dropped one; with 32 none
# of its dataset, rounds and flights does (experiments/results.md, "Closed loop", 32 capsule
# candidates)
RING_CANDIDATES = (20, 32, 32, 24)


class RingSpec(NamedTuple):
  """The ring (static: part of a compiled program)."""
  view: raycast.CameraSpec   # each of the four views: square, 90 degrees
  radius_m: float            # the tube the clearance tests: the drone's radius and its margin
  range_m: float             # clearance reported at most (and where nothing is seen)
  directions: int = DIRECTIONS   # headings of the clearance, the four views' first


def spec_of(camera_cfg, radius_m: float) -> RingSpec | None:
  """The `RingSpec` of a `camera` config section (None: `ring_pixels = 0`, no ring)."""
  if not camera_cfg.ring_pixels:
    return None
  n = int(camera_cfg.ring_pixels)
  view = raycast.CameraSpec(width=n, height=n, fovy_deg=90.0, max_range_m=camera_cfg.ring_range_m,
                            candidates=tuple(camera_cfg.ring_candidates))
  return RingSpec(view=view, radius_m=float(radius_m), range_m=float(camera_cfg.ring_range_m),
                  directions=int(camera_cfg.ring_directions))


def turns() -> np.ndarray:
  """(4, 3, 3) world-frame rotations about the vertical by 0, 90, 180 and 270 degrees."""
  a = np.pi / 2 * np.arange(DIRECTIONS)
  c, s, zero, one = np.cos(a), np.sin(a), np.zeros(DIRECTIONS), np.ones(DIRECTIONS)
  return np.stack([np.stack([c, -s, zero], -1), np.stack([s, c, zero], -1),
                   np.stack([zero, zero, one], -1)], 1).astype(np.float32)


def observe(spec: RingSpec, prims, cam_pos, cam_mat, pos, quat, corrupt=None):
  """The ring at the camera pose (cam_pos, cam_mat camera-to-world) of a drone at `pos` with
  attitude `quat`: ((spec.directions,) float32 clearance in m, capped at `spec.range_m`, in
  headings counterclockwise from forward (4: forward, left, backward, right); (4,) int32
  in-view geoms per type the views dropped, the most of any view). corrupt: the views'
  depth (4, n, n) m -> what a real range sensor reports of it (`render.noise`), or None:
  the ideal depth."""
  mats = jnp.asarray(turns()) @ jnp.asarray(cam_mat).reshape(3, 3)           # (4, 3, 3)
  depth, dropped = jax.vmap(
      lambda m: raycast.render_depth(prims, cam_pos, m, spec.view, return_overflow=True))(mats)
  if corrupt is not None:
    depth = corrupt(depth)
  pts, valid = jax.vmap(lambda d, m: memory.frame_points(spec.view, d, cam_pos, m, 1))(depth, mats)
  seen = memory.PointMemory(points=pts.reshape(1, -1, 3), valid=valid.reshape(1, -1),
                            count=jnp.int32(1))
  clear = memory.clearance(seen, pos, quat, spec.directions, spec.radius_m, spec.range_m)
  return clear, jnp.max(dropped, axis=0)


def cardinal(clear):
  """The clearance forward, left, backward and right (..., 4) of a ring's `clear` (..., D)
  (None: None): what the rules read."""
  return None if clear is None else clear[..., ::clear.shape[-1] // DIRECTIONS]


def nearer(remembered, clear):
  """The clearance a pilot reads (..., D): the memory's `remembered` (..., D) with the ring's
  `clear` (..., 4 or D) taken where nearer in its headings (the four D / 4 apart, or all D),
  or either alone (the other None; both None: None)."""
  if remembered is None or clear is None:
    return clear if remembered is None else remembered
  if clear.shape[-1] == remembered.shape[-1]:
    return jnp.minimum(remembered, clear)
  step = remembered.shape[-1] // DIRECTIONS
  near = jnp.minimum(remembered[..., ::step], clear)
  return remembered.at[..., ::step].set(near)
