"""What the camera saw, remembered: the returns of the last few frames as world points, and the
clearance around the drone they show, also beside and behind it where the camera does not look.

A forward camera of 60 degrees sees nothing of what lies beside the drone: a strafe or a step
back flies into scenery that left the view a moment before (experiments/results.md, "Closed
loop", which way the pilots move into the scenery). A drone that knows its pose (what its
visual-inertial odometry reports; the simulated drone's own) can keep the points of the frames
it saw in the world frame and ask where they are now. Each frame adds its nearest return per
block of pixels; the memory keeps the last F frames in a ring; `clearance` is how far the
drone could fly level in each of a few headings (forward, left, backward, right) before it
meets a remembered point.

Pure functions of arrays: a policy carries a `PointMemory` from step to step, and
`clearance_of_frames` replays stored frames in their order, so the dataset and a flight give
the same input for the same frames.
"""

from __future__ import annotations

from typing import NamedTuple

import flax
import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import transforms as tf
from jaxnav.render import raycast


class MemorySpec(NamedTuple):
  """How a pilot remembers what it saw (static: part of a compiled program)."""
  frames: int          # frames remembered (the current one included)
  block: int           # each block x block pixels adds its nearest return
  directions: int      # headings of `clearance` (a multiple of 4: forward, left, back, right)
  radius_m: float      # the tube `clearance` tests: the drone's radius and its margin
  range_m: float       # clearance reported at most (and where nothing is remembered)

  def rules_view(self) -> np.ndarray:
    """The indices of forward, left, backward and right among the headings."""
    return np.arange(4) * (self.directions // 4)


@flax.struct.dataclass
class PointMemory:
  points: jax.Array   # (F, P, 3) world points of the last F frames; slot = count % F
  valid: jax.Array    # (F, P) bool: a return (an empty slot or block has none)
  count: jax.Array    # () int32 frames remembered so far


def empty(frames: int, per_frame: int) -> PointMemory:
  return PointMemory(points=jnp.zeros((frames, per_frame, 3), jnp.float32),
                     valid=jnp.zeros((frames, per_frame), bool), count=jnp.int32(0))


def points_per_frame(spec: raycast.CameraSpec, block: int) -> int:
  return (spec.height // block) * (spec.width // block)


def frame_points(spec: raycast.CameraSpec, depth_m, cam_pos, cam_mat, block: int):
  """The nearest return of each block x block pixels of a z-depth frame (H, W) (0: none) as
  world points (P, 3), and (P,) whether the block has a return. cam_mat: camera-to-world."""
  h, w = spec.height // block, spec.width // block
  rays = jnp.asarray(raycast.ray_directions(spec)).reshape(spec.height, spec.width, 3)
  z = depth_m[:h * block, :w * block].reshape(h, block, w, block).transpose(0, 2, 1, 3)
  z = z.reshape(h * w, block * block)
  r = rays[:h * block, :w * block].reshape(h, block, w, block, 3).transpose(0, 2, 1, 3, 4)
  r = r.reshape(h * w, block * block, 3)
  nearest = jnp.argmin(jnp.where(z > 0, z, jnp.inf), axis=1)
  zn = jnp.take_along_axis(z, nearest[:, None], axis=1)[:, 0]
  rn = jnp.take_along_axis(r, nearest[:, None, None], axis=1)[:, 0]
  cam = rn * (zn / -rn[:, 2])[:, None]                                 # z-depth along -z (MuJoCo)
  return cam_pos + cam @ cam_mat.T, zn > 0


def start(spec: MemorySpec, camera: raycast.CameraSpec) -> PointMemory:
  return empty(spec.frames, points_per_frame(camera, spec.block))


def observe(spec: MemorySpec, camera: raycast.CameraSpec, memory: PointMemory, depth_m, cam_pos,
            cam_mat, pos, quat):
  """One frame remembered, and the clearance it leaves: (memory', (directions,) float32)."""
  memory = remember(memory, *frame_points(camera, depth_m, cam_pos, cam_mat, spec.block))
  return memory, clearance(memory, pos, quat, spec.directions, spec.radius_m, spec.range_m)


def remember(memory: PointMemory, points, valid) -> PointMemory:
  """The memory with one more frame's points (P, 3) and valid (P,), the oldest forgotten."""
  slot = memory.count % memory.points.shape[0]
  return PointMemory(points=memory.points.at[slot].set(points.astype(jnp.float32)),
                     valid=memory.valid.at[slot].set(valid), count=memory.count + 1)


def bearings(directions: int) -> np.ndarray:
  """(directions,) float64 the headings of a clearance, rad counterclockwise from straight
  ahead in the heading frame: heading k at 2 pi k / directions (with 4: forward, left,
  backward, right)."""
  return 2 * np.pi * np.arange(directions) / directions


def clearance(memory: PointMemory, pos, quat, directions: int, radius_m: float, range_m: float):
  """(directions,) float32 how far (m) the drone at `pos` can fly level in each of
  `directions` headings before its tube of `radius_m` meets a remembered point: heading k is
  the bearing 2 pi k / directions, counterclockwise from straight ahead in the heading frame
  (yaw only; with 4: forward, left, backward, right), the tube the rules test ahead
  (`expert.rules.tubes`) turned that way. `range_m` where none is nearer."""
  rel = memory.points.reshape(-1, 3) - pos
  yaw = tf.quat_yaw(quat)
  c, s = jnp.cos(yaw), jnp.sin(yaw)
  x = c * rel[:, 0] + s * rel[:, 1]                                    # heading frame
  y = -s * rel[:, 0] + c * rel[:, 1]
  bearing = bearings(directions)
  cb, sb = np.cos(bearing)[:, None], np.sin(bearing)[:, None]          # (D, 1)
  # per coordinate, not a norm over a coordinate axis: XLA on the CPU fuses it
  along = cb * x[None] + sb * y[None]                                  # (D, P)
  across = -sb * x[None] + cb * y[None]
  inside = (memory.valid.reshape(-1)[None] & (along > 0) & (along < range_m)
            & (jnp.square(across) + jnp.square(rel[None, :, 2]) < radius_m ** 2))
  return jnp.min(jnp.where(inside, along, range_m), axis=1).astype(jnp.float32)


def mirror_directions(directions: int) -> np.ndarray:
  """(directions,) int32 the heading each one becomes in the left-right mirror world (bearing
  negated): k -> (directions - k) % directions."""
  return ((directions - np.arange(directions)) % directions).astype(np.int32)


def clearance_of_frames(spec: MemorySpec, camera: raycast.CameraSpec, frames: dict,
                        episodes_per_call: int = 64) -> np.ndarray:
  """(N, directions) float32 `clearance` at every stored frame (a split's fields: episode, step,
  depth_mm, cam_pos, cam_mat, pos, quat; in (episode, step) order), each episode replayed from
  its first stored frame with the memory a flight keeps: what the policy that flew it would
  have had (a frame that does not follow the one before starts an empty memory)."""
  episode, step = np.asarray(frames["episode"]), np.asarray(frames["step"])
  n = len(episode)
  begins = np.ones(n, bool)                                           # not the step after the last
  begins[1:] = (episode[1:] != episode[:-1]) | (step[1:] != step[:-1] + 1)
  stream = np.cumsum(begins) - 1                                      # one stream per run
  first = np.flatnonzero(begins)
  row = np.arange(n) - first[stream]
  steps = int(row.max()) + 1 if n else 0

  def one(depth_mm, cam_pos, cam_mat, pos, quat):
    def body(mem, xs):
      d, cp, cm, p, q = xs
      return observe(spec, camera, mem, raycast.mm_to_depth(d), cp, cm.reshape(3, 3), p, q)
    return jax.lax.scan(body, start(spec, camera), (depth_mm, cam_pos, cam_mat, pos, quat))[1]

  run = jax.jit(jax.vmap(one, in_axes=1, out_axes=1))
  out = np.full((n, spec.directions), spec.range_m, np.float32)
  keys = ("depth_mm", "cam_pos", "cam_mat", "pos", "quat")
  width = max(1, min(episodes_per_call, len(first)))
  for lo in range(0, len(first), width):     # padded to whole blocks: one compiled program
    sel = np.flatnonzero((stream >= lo) & (stream < lo + width))
    laid = []
    for k in keys:
      values = np.asarray(frames[k][sel])
      grid = np.zeros((steps, width) + values.shape[1:], values.dtype)
      grid[row[sel], stream[sel] - lo] = values
      laid.append(grid)
    if steps:   # a padded stream's frames come after its last real one: they change nothing
      got = np.asarray(run(*laid))
      out[sel] = got[row[sel], stream[sel] - lo]
  return out
