"""The rule-based pilot: the expert's rules on what the camera sees, the yardstick a learned policy must beat.

The expert's rules (`jaxnav/expert/pilot.py`: turn toward the victim, climb to its height,
fly on while the tube ahead is open, back off when the scenery is close, detour to the
nearest open gap) run here on the current depth frame alone, back-projected to points in
the heading frame with the drone's attitude (what its IMU reports), plus the victim vector.
Nothing privileged: no obstacle list, no bird positions or velocities, no map, no safety
rollout. What it cannot see (beside and behind the camera, birds arriving from the side) it
flies into, as a hand-written reactive controller on a real drone would. Flights of it, of
the model and of the expert over the same scenes (`jaxnav.fly`) tell how much of the
expert's success a depth camera can explain with rules, and how much the model learned.

It reuses the expert's thresholds (`expert.turn_enter_deg`, `tube_length_m`,
`free_margin_m`, `backoff_m`, `gap_search_m`, ...), so the two differ in what they know,
not in how they are tuned, and its memory is the action it flew last (the hysteresis bands).
Flown beside a model that remembers the frames it saw (`render.memory`), it remembers them
too, and neither backs nor strafes into the scenery they show.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from jaxnav import transforms as tf
from jaxnav.expert import pilot
from jaxnav.render import raycast, ring
from jaxnav.render.camera import Observation, spec_of


def points(env, obs, pos, quat) -> tuple[jnp.ndarray, jnp.ndarray]:
  """The depth frame as (H*W, 3) points in the heading frame (x forward, y left, z up, from
  the drone's centre `pos`; yaw only, the tilt taken out) and (H*W,) whether the pixel has a
  return. quat: the drone's attitude (what its IMU reports)."""
  rays = raycast.ray_directions(spec_of(env.cfg.camera))                           # MuJoCo camera frame
  z = obs.depth_m.reshape(-1)                                         # along the optical axis
  cam = jnp.asarray(rays) * (z / -rays[:, 2])[:, None]
  world = obs.cam_pos + cam @ obs.cam_mat.T
  yaw = tf.quat_yaw(quat)
  c, s = jnp.cos(yaw), jnp.sin(yaw)
  rel = world - pos
  heading = jnp.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], -1)
  return heading, z > 0


def tubes(env, pts, seen, lateral: np.ndarray, heights: np.ndarray, length: float):
  """For each offset (lateral y, height z) of the straight forward tube: the distance (m) to
  the first point inside it within `length` (inf: open as far as the camera shows)."""
  radius = env.cfg.expert.free_margin_m + env.cfg.sim.collision_radius_m
  off = np.stack([lateral, heights], -1).astype(np.float32)                   # (K, 2)
  # the two squares added as two (K, N) terms, not summed over a (K, N, 2) difference: the
  # same numbers, and XLA on the CPU fuses it into one pass (15x faster at K = 57, 64x64)
  d2 = (jnp.square(pts[None, :, 1] - off[:, 0, None])
        + jnp.square(pts[None, :, 2] - off[:, 1, None]))                      # (K, N)
  inside = seen & (d2 < radius ** 2) & (pts[None, :, 0] > 0) & (pts[None, :, 0] < length)
  return jnp.min(jnp.where(inside, pts[None, :, 0], jnp.inf), axis=1)


def command(env, obs, pos, quat, prev: jnp.ndarray, clear: jnp.ndarray | None = None) -> jnp.ndarray:
  """(4,) the command the rules want from the frame `obs` (an `Observation`: depth, victim
  vector, camera pose) seen from pose (pos, quat): vx, vy, vz (m/s), yaw rate (rad/s).

  prev: (4,) the command of the action flown last (zeros at first). clear: None, or (4,) how
  far the remembered points leave the drone free forward, left, backward and right
  (`render.memory.clearance`): the rules then neither back off nor detour sideways into
  scenery nearer than `expert.backoff_m` (the tube ahead stays the frame's: with the
  memory's points ahead too they backed off more often, into what they had never seen,
  and flew worse on the tune scenes)."""
  ecfg = env.cfg.expert
  vmax = pilot.limits(np.asarray(env.actions))
  victim = obs.victim
  bearing = jnp.arctan2(victim[1], victim[0])
  height_error = victim[2] + env.cfg.sim.goal_height_m
  turning = ((jnp.abs(bearing) > jnp.radians(jnp.where(
      jnp.sign(prev[3]) == jnp.sign(bearing), ecfg.turn_exit_deg, ecfg.turn_enter_deg)))
             & (jnp.linalg.norm(victim[:2]) > env.cfg.sim.goal_radius_m))
  climbing = jnp.abs(height_error) > jnp.where(jnp.sign(prev[2]) == jnp.sign(height_error),
                                              ecfg.climb_exit_m, ecfg.climb_enter_m)

  pts, seen = points(env, obs, pos, quat)
  n = int(round(ecfg.gap_search_m / ecfg.gap_step_m))
  m = int(round(ecfg.vertical_search_m / ecfg.gap_step_m))
  side = ecfg.gap_step_m * np.arange(1, n + 1)
  up = ecfg.gap_step_m * np.arange(1, m + 1)
  zeros_n, zeros_m = np.zeros(n), np.zeros(m)
  lateral = np.concatenate([[0.0], side, -side, zeros_m, zeros_m])
  heights = np.concatenate([[0.0], zeros_n, zeros_n, up, -up])
  ahead = tubes(env, pts, seen, lateral, heights, max(ecfg.tube_length_m, ecfg.gap_depth_m))
  blocked_at = ahead[0]
  free = blocked_at > ecfg.tube_length_m
  gap_open = ahead[1:] > ecfg.gap_depth_m                                    # (2n + 2m,)
  offset = np.concatenate([side, side, up, up])
  groups = np.repeat(np.arange(4), [n, n, m, m])                             # left, right, up, down
  # nearest open offset per direction (inf: none), in seconds at that direction's top speed
  dist = jnp.stack([jnp.min(jnp.where(gap_open & (groups == g), offset, jnp.inf)) for g in range(4)])
  if clear is not None:   # left, right: no detour into scenery the camera no longer sees
    dist = jnp.where(jnp.asarray([clear[1], clear[3], np.inf, np.inf]) < ecfg.backoff_m,
                     jnp.inf, dist)
  cost = dist / vmax[[1, 1, 2, 2]] + 1e-3 * jnp.where(bearing >= 0, jnp.array([0., 1, 1, 1]),
                                                      jnp.array([1., 0, 1, 1]))
  detour_cmd = jnp.zeros((4, 4)).at[jnp.arange(4), jnp.array([1, 1, 2, 2])].set(
      jnp.asarray([vmax[1], -vmax[1], vmax[2], -vmax[2]]))
  # a detour flown last goes on while the tube ahead stays blocked (a wall is followed)
  flown = jnp.all(jnp.sign(prev) == jnp.sign(detour_cmd), axis=1) & jnp.isfinite(dist)
  cost = jnp.where(flown, -1.0, cost)
  zero = jnp.zeros(4)
  back_open = True if clear is None else clear[2] >= ecfg.backoff_m
  cruise = jnp.select(
      [free, (blocked_at < ecfg.backoff_m) & back_open, jnp.any(jnp.isfinite(cost))],
      [zero.at[0].set(vmax[0]), zero.at[0].set(-vmax[0]), detour_cmd[jnp.argmin(cost)]],
      zero.at[3].set(jnp.where(bearing >= 0, 1.0, -1.0) * vmax[3]))           # boxed in: turn
  climb = zero.at[2].set(jnp.sign(height_error) * vmax[2])
  turn = zero.at[3].set(jnp.sign(bearing) * vmax[3])
  return jnp.where(turning, turn, jnp.where(climbing, climb, cruise))


def label_frames(env, frames: dict[str, np.ndarray], flown_last: np.ndarray,
                 batch: int = 512, progress: bool = False) -> np.ndarray:
  """(N,) int32 the rules' action on every stored frame (a dataset split's fields: depth_mm,
  victim, cam_pos, cam_mat, pos, quat; mapped ones are read a batch at a time), given the
  action flown before each (-1: none): the windowed score of the rules in `jaxnav.evaluate`,
  and the labels of `train.teacher = "rules"`. Frames recorded with a ring of range cameras
  (`ring`) give the rules its clearance, as in flight."""
  table = np.asarray(env.actions)
  prev = np.where(flown_last[:, None] >= 0, table[np.maximum(flown_last, 0)], 0.0).astype(np.float32)

  @jax.jit
  def act(depth_mm, victim, cam_pos, cam_mat, pos, quat, prev, four):
    def one(d, v, cp, cm, p, q, pr, clear):
      obs = Observation(raycast.mm_to_depth(d), v, cp, cm.reshape(3, 3), jnp.zeros(4, jnp.int32))
      return pilot.nearest_action(table, command(env, obs, p, q, pr, clear))
    return jax.vmap(one)(depth_mm, victim, cam_pos, cam_mat, pos, quat, prev, four)

  keys = ("depth_mm", "victim", "cam_pos", "cam_mat", "pos", "quat")
  n = len(flown_last)
  out = np.zeros(n, np.int32)
  starts = range(0, n, batch)
  for i in tqdm(starts, desc="the rules label the frames", unit="batch", leave=False,
                disable=not progress):   # padded to whole batches: one compiled program
    idx = np.minimum(np.arange(i, i + batch), n - 1)
    four = ring.cardinal(np.asarray(frames["ring"][idx])) if "ring" in frames else None
    got = act(*(np.asarray(frames[k][idx]) for k in keys), prev[idx], four)
    out[i:i + batch] = np.asarray(got)[:min(batch, n - i)]
  return out
