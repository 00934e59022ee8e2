"""The pilot expert: privileged safety, with intent a camera and the victim vector can explain.

The paper's labels failed because they did not follow from what the drone sees. The
`planner` expert fixed consistency (labels are the drone's own actions) but not
observability: its sub-goal search looks 360 degrees around the drone, and its score
makes it alternate "forward" and "yaw" at every threshold, so the same frames carry
different labels. The pilot flies the way a person with a forward camera would, one
manoeuvre at a time:

1. Turn: yaw toward the victim while its bearing exceeds `turn_enter_deg`; once turning,
   keep turning until it is below `turn_exit_deg` (hysteresis on the action flown last,
   which the frame sequence shows as image motion). With the map (`route_cell_m` > 0,
   expert/route.py) the target is the farthest point of the shortest route that is in a
   straight line of sight: the victim in the open, the corner the route turns around
   behind an obstacle. Without it, a pilot that only aims at the victim loops in clutter
   (detour to the nearest gap, fly on, detour back) until the episode times out.
2. Climb: climb or descend toward the inspection height above the victim while the
   height error exceeds `climb_enter_m` (down to `climb_exit_m` once started), the
   vertical rollout is safe and the tube at the height it heads for is open (so a detour
   under foliage or over a rock is not undone before it is passed).
3. Cruise: fly forward while the straight tube ahead (`tube_length_m`, the part of the
   scene the camera looks at) keeps `free_margin_m` of clearance to the scenery
   and no bird is predicted to hit the forward rollout within `crash_horizon_s`. If only
   a bird blocks it, hover and let it pass (once waiting, until the forward rollout misses
   the birds by `bird_resume_m`: a bird's random walk would flick a bare threshold on and
   off from frame to frame, and a one-frame wait is a label no camera can time); if the
   scenery closes the tube within
   `backoff_m`, back off; else detour to the gap reached soonest: an offset tube, open
   for `gap_depth_m` (no dead-end pockets), up to `gap_search_m` to either side or
   `vertical_search_m` up or down, visible as far depth. A detour flown last goes on
   while it is safe, so a wall is followed rather than oscillated along as gaps come
   into and out of the camera's view. Cornered (every option would hit something): the
   safe action with the most room.

Every action is then scored by how close its command is to the manoeuvre's, minus
`collision_penalty` when its privileged rollout (every obstacle, birds extrapolated by
`bird_prediction`) predicts a contact within `crash_horizon_s`, plus a small clearance
tie-break: a blocked manoeuvre falls to the nearest safe action. When every action is
predicted to hit something (a bird closing in), with `escape_by_room` the one that keeps
the most room within `crash_horizon_s` wins, whatever the manoeuvre (without it a wanted
turn went on into the bird). Any action table works: manoeuvres are commands (vx, vy,
vz, yaw rate) and the scoring picks the closest configured action.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxnav.expert import planner, route
from jaxnav import transforms as tf
from jaxnav.sim.env import Env, EnvState


def limits(table: np.ndarray) -> np.ndarray:
  """(4,) the largest magnitude of each command component in the table (1 where none)."""
  m = np.max(np.abs(table), axis=0)
  return np.where(m > 0, m, 1.0)


def similarity(table: np.ndarray, want: jnp.ndarray) -> jnp.ndarray:
  """(A,) how close each action's command is to the wanted one (0 = equal; each component
  scaled by the table's largest magnitude of it)."""
  return -jnp.sum(jnp.square((jnp.asarray(table) - want) / jnp.asarray(limits(table))), axis=1)


def nearest_action(table: np.ndarray, want: jnp.ndarray) -> jnp.ndarray:
  """() int32, the configured action whose command is nearest to `want`."""
  return jnp.argmax(similarity(table, want)).astype(jnp.int32)


def corridor(env: Env, state: EnvState, seen, prims) -> dict[str, jnp.ndarray]:
  """The straight forward tube from the drone and from lateral and vertical offsets.

  The tube is `tube_length_m` long along the current heading and needs `free_margin_m`
  of clearance to the scenery `seen` (what the camera looks at, independent of the
  drone's velocity). Offsets go out to `gap_search_m` sideways and `vertical_search_m`
  up and down, in `gap_step_m` steps; the path to an offset is tested against every
  obstacle (`prims`: the camera does not see beside the drone, its safety layer does).
  Returns:
    free: () bool, the tube from the drone's position is open;
    blocked_at: () m, how far ahead it first closes (inf when free);
    gaps: (4,) m, the nearest offset to the left, right, up and down whose tube is open
      and whose path is clear (inf: none). The camera sees such gaps as far depth;
    heights, height_open: (K,) vertical offsets (m) and whether the tube there is open.
  """
  ecfg = env.cfg.expert
  n = int(round(ecfg.gap_search_m / ecfg.gap_step_m))
  m = int(round(ecfg.vertical_search_m / ecfg.gap_step_m))
  lateral = ecfg.gap_step_m * np.arange(-n, n + 1)                             # (J,)
  heights = ecfg.gap_step_m * np.arange(-m, m + 1)                             # (K,)
  depth = max(ecfg.gap_depth_m, ecfg.tube_length_m)
  ahead = np.linspace(0.0, depth, int(np.ceil(ecfg.lookahead_samples * depth / ecfg.tube_length_m)) + 1)
  yaw = tf.quat_yaw(state.data.qpos[3:7])
  fwd = jnp.stack([jnp.cos(yaw), jnp.sin(yaw), 0.0])
  left = jnp.stack([-jnp.sin(yaw), jnp.cos(yaw), 0.0])
  up = jnp.array([0.0, 0.0, 1.0])
  start = state.data.qpos[:3] + jnp.concatenate(
      [lateral[:, None] * left, heights[:, None] * up])                        # (J+K, 3)
  pts = start[:, None, :] + ahead[None, :, None] * fwd                         # (J+K, S, 3)

  def is_open(p, points):
    return planner.scenery_clearance(env, p, points) >= ecfg.free_margin_m

  clear = is_open(seen, pts)                                                   # (J+K, S)
  tube, path = jnp.all(clear, axis=1), is_open(prims, start)
  near = ahead <= ecfg.tube_length_m + 1e-6
  j = lateral.size

  def nearest(sel, dist):
    """The nearest open tube among offsets `sel` (ordered outward) reachable in a straight line."""
    reach = jnp.cumprod(path[sel]) > 0
    return jnp.min(jnp.where(tube[sel] & reach, dist, jnp.inf))

  out_l, out_r = np.arange(n + 1, j), np.arange(n - 1, -1, -1)
  out_u, out_d = j + np.arange(m + 1, 2 * m + 1), j + np.arange(m - 1, -1, -1)
  gaps = jnp.stack([nearest(out_l, lateral[n + 1:]), nearest(out_r, -lateral[:n][::-1]),
                    nearest(out_u, heights[m + 1:]), nearest(out_d, -heights[:m][::-1])])
  return dict(free=jnp.all(clear[n] | ~near), blocked_at=jnp.min(jnp.where(clear[n], jnp.inf, ahead)),
              gaps=gaps, heights=heights, height_open=tube[j:])


def manoeuvre(env: Env, state: EnvState, prims, crash: jnp.ndarray,
              margin: jnp.ndarray, bird_room: jnp.ndarray) -> jnp.ndarray:
  """(4,) the command the pilot wants now: vx, vy, vz (m/s, heading frame), yaw rate (rad/s).

  crash: (A,) whether each action's rollout hits something (birds included) soon;
  margin: (A,) the smallest clearance along it (m); bird_room: (A,) its smallest clearance
  to the birds (m) within `crash_horizon_s`.
  """
  ecfg = env.cfg.expert
  table = np.asarray(env.actions)
  vmax = limits(table)
  ahead, backs = int(np.argmax(table[:, 0])), int(np.argmin(table[:, 0]))
  stay = int(np.argmin(np.sum(np.abs(table) / vmax, axis=1)))   # the action nearest to hovering
  # detour directions: left, right, up, down (the configured actions closest to each)
  detours = np.array([np.argmax(table[:, 1]), np.argmin(table[:, 1]),
                      np.argmax(table[:, 2]), np.argmin(table[:, 2])])
  detour_cmd = np.zeros((4, 4))
  detour_cmd[[0, 1, 2, 3], [1, 1, 2, 2]] = [vmax[1], -vmax[1], vmax[2], -vmax[2]]

  victim = env.victim_vector(state)
  # Bearing from the heading the controller is turning to, not the lagging actual one:
  # stopping on the actual heading overshoots by the lag and the turns oscillate.
  yaw = tf.quat_yaw(state.data.qpos[3:7])
  bearing = tf.wrap_angle(jnp.arctan2(victim[1], victim[0]) + yaw - state.yaw_ref)
  horizontal = jnp.linalg.norm(victim[:2])
  height_error = victim[2] + env.cfg.sim.goal_height_m
  prev = jnp.where(state.prev_action >= 0,
                   jnp.asarray(table)[jnp.maximum(state.prev_action, 0)], jnp.zeros(4))
  if state.route.shape[-1]:
    # with the map (expert/route.py): at the farthest point of the route in sight, which
    # is the victim in the open and the corner the route turns around behind an obstacle
    aim, found = route.waypoint(env, state)
    to_aim = aim - state.data.qpos[:2]
    bearing = jnp.where(found, tf.wrap_angle(jnp.arctan2(to_aim[1], to_aim[0]) - state.yaw_ref),
                        bearing)
    # A turn toward a waypoint behind the drone keeps its direction: the bearing's sign
    # flips at +-180 degrees, and turning back and forth there is a loop no camera explains.
    bearing = jnp.where((prev[3] != 0) & (jnp.abs(bearing) > 0.75 * jnp.pi),
                        jnp.sign(prev[3]) * jnp.abs(bearing), bearing)
  tube = corridor(env, state, planner.perceived(env, state, prims, ecfg.pilot_perception)[0], prims)

  turn_in = jnp.radians(ecfg.turn_enter_deg)
  turn_out = jnp.radians(ecfg.turn_exit_deg)
  was_turning = jnp.sign(prev[3]) == jnp.sign(bearing)
  turning = ((jnp.abs(bearing) > jnp.where(was_turning, turn_out, turn_in))
             & (horizontal > env.cfg.sim.goal_radius_m))
  # toward the inspection height, while the vertical rollout is safe and the tube at the
  # height it heads for is open (a detour under or over an obstacle is not undone early)
  was_climbing = jnp.sign(prev[2]) == jnp.sign(height_error)
  climb_ok = jnp.where(height_error > 0, ~crash[detours[2]], ~crash[detours[3]])
  goal_dz = jnp.clip(height_error, tube["heights"][0], tube["heights"][-1])
  goal_open = tube["height_open"][jnp.argmin(jnp.abs(tube["heights"] - goal_dz))]
  climbing = ((jnp.abs(height_error) > jnp.where(was_climbing, ecfg.climb_exit_m,
                                                 ecfg.climb_enter_m)) & climb_ok & goal_open)

  # Blocked ahead: detour to the gap reached soonest (offset / speed). The detour flown
  # last goes on while it stays safe (a wall is followed, not oscillated along as gaps
  # come into and out of view); a vertical one only toward a gap (no endless climb).
  # With no gap in sight: sideways, toward the victim first.
  safe = ~crash[detours]
  gaps = tube["gaps"]
  # ties go toward the victim's side, so the pilot is its own mirror image (train.mirror_prob)
  toward = jnp.where(bearing >= 0, jnp.array([0.0, 1.0, 0.0, 0.0]), jnp.array([1.0, 0.0, 0.0, 0.0]))
  cost = jnp.where(jnp.isfinite(gaps), gaps / vmax[[1, 1, 2, 2]] + 1e-3 * toward,
                   jnp.array([1e3, 1e3, jnp.inf, jnp.inf]) + toward)
  flown = jnp.all(jnp.sign(prev) == jnp.sign(jnp.asarray(detour_cmd)), axis=1)   # (4,)
  keep = flown & safe & ((jnp.arange(4) < 2) | jnp.isfinite(gaps))
  cost = jnp.where(keep, -1.0, jnp.where(safe, cost, jnp.inf))
  detour = jnp.asarray(detour_cmd)[jnp.argmin(cost)]
  can_detour = jnp.any(jnp.isfinite(cost))

  # A bird wait ends only once the forward rollout passes the birds with `bird_resume_m`
  # to spare (hysteresis: a bird's random walk would flick the wait on and off each frame).
  waiting = (state.prev_action == stay) & (bird_room[ahead] < ecfg.bird_resume_m)
  zero = jnp.zeros(4)
  back_ok = ~crash[backs]
  # cornered (every manoeuvre below would hit something): the safe action with most room
  escape = jnp.asarray(table)[jnp.argmax(margin - 1e3 * crash)]
  cruise = jnp.select(
      [tube["free"] & ~crash[ahead] & ~waiting,           # open ahead: fly on
       tube["free"] & ~crash[stay],                       # a bird crossing: let it pass
       (tube["blocked_at"] < ecfg.backoff_m) & back_ok,   # too close: back off
       can_detour,                                        # blocked further ahead: to a gap
       back_ok],
      [zero.at[0].set(vmax[0]), zero, zero.at[0].set(-vmax[0]), detour, zero.at[0].set(-vmax[0])],
      escape)
  climb = zero.at[2].set(jnp.sign(height_error) * vmax[2])
  turn = zero.at[3].set(jnp.sign(bearing) * vmax[3])
  return jnp.where(turning, turn, jnp.where(climbing, climb, cruise))


def scores(env: Env, state: EnvState) -> jnp.ndarray:
  """(A,) score of every action from this state (higher is better)."""
  ecfg = env.cfg.expert
  prims = planner.nearby(env, state)
  _, _, t, clear, birds, crash = planner.rollout_clearance(env, state, prims)
  margin = jnp.clip(jnp.min(clear, axis=1), -1.0, 1.0)
  soon = t <= ecfg.crash_horizon_s + 1e-6
  bird_room = jnp.min(jnp.where(soon, birds, jnp.inf), axis=1)
  want = manoeuvre(env, state, prims, crash, margin, bird_room)
  score = similarity(np.asarray(env.actions), want) - ecfg.collision_penalty * crash + 1e-3 * margin
  if not ecfg.escape_by_room:
    return score
  # every action predicted to hit something (a bird closing in): the one with the most room
  room = jnp.min(jnp.where(soon, clear, jnp.inf), axis=1)
  return jnp.where(jnp.all(crash), room, score)
