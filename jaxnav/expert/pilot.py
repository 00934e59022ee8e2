"""The pilot expert: privileged safety, with intent a camera and the victim vector can explain.

The paper's labels failed because they did not follow from what the drone sees. The
`planner` expert fixed consistency (labels are the drone's own actions) but not
observability: its sub-goal search looks 360 degrees around the drone, and its score
makes it alternate "forward" and "yaw" at every threshold, so the same frames carry
different labels. The pilot flies the way a person with a forward camera would, one
manoeuvre at a time:

1. Turn: yaw toward the victim while its bearing exceeds `turn_enter_deg`; once turning,
   keep turning until it is below `turn_exit_deg` (hysteresis on the action flown last,
   which the frame sequence shows as image motion).
2. Climb: climb or descend toward the inspection height above the victim while the
   height error exceeds `climb_enter_m` (down to `climb_exit_m` once started) and the
   vertical rollout is safe.
3. Cruise: fly forward while the straight tube ahead (`tube_length_m`, the part of the
   scene the camera looks at) keeps `free_margin_m` of clearance to the scenery
   and no bird is predicted to hit the forward rollout within `crash_horizon_s`. If only
   a bird blocks it, hover and let it pass; if the scenery closes the tube within
   `backoff_m`, back off; else strafe toward the nearest gap (an open tube to the side,
   visible as far depth; the side flown last wins within `gap_slack_m`; when the
   privileged rollout of that strafe hits something, the other gap, else back off).

Every action is then scored by how close its command is to the manoeuvre's, minus
`collision_penalty` when its privileged rollout (every obstacle, birds extrapolated)
predicts a contact within `crash_horizon_s`, plus a small clearance tie-break: a blocked
manoeuvre falls to the nearest safe action. Any action table works: manoeuvres are
commands (vx, vy, vz, yaw rate) and the scoring picks the closest configured action.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxnav.expert import planner
from jaxnav.sim import collision
from jaxnav.sim import transforms as tf
from jaxnav.sim.env import Env, EnvState


def _limits(table: np.ndarray) -> np.ndarray:
  """(4,) the largest magnitude of each command component in the table (1 where none)."""
  m = np.max(np.abs(table), axis=0)
  return np.where(m > 0, m, 1.0)


def corridor(env: Env, state: EnvState, prims) -> dict[str, jnp.ndarray]:
  """The straight forward tube from the drone and from lateral offsets, against the scenery.

  The tube is `tube_length_m` long along the current heading and needs
  `free_margin_m` of clearance (what the camera sees straight ahead, independent of the
  drone's velocity). Returns:
    free: () bool, the tube from the drone's position is open;
    blocked_at: () m, how far ahead it first closes (inf when free);
    gap_left, gap_right: () m, the nearest lateral offset whose tube is open and that the
      drone can strafe to (the sideways path is clear too), out to `gap_search_m` in
      `gap_step_m` steps (inf: none). The camera sees such gaps as far depth.
  """
  ecfg = env.cfg.expert
  n = int(round(ecfg.gap_search_m / ecfg.gap_step_m))
  offsets = ecfg.gap_step_m * np.arange(-n, n + 1)                             # (J,)
  ahead = np.linspace(0.0, ecfg.tube_length_m, ecfg.lookahead_samples + 1)    # (S,)
  yaw = tf.quat_yaw(state.data.qpos[3:7])
  fwd = jnp.stack([jnp.cos(yaw), jnp.sin(yaw), 0.0])
  left = jnp.stack([-jnp.sin(yaw), jnp.cos(yaw), 0.0])
  pts = (state.data.qpos[:3] + offsets[:, None, None] * left + ahead[None, :, None] * fwd)
  clear = (collision.obstacle_clearance(prims, pts.reshape(-1, 3)).reshape(pts.shape[:2])
           - env.cfg.sim.collision_radius_m) >= ecfg.free_margin_m                # (J, S)
  tube = jnp.all(clear, axis=1)
  path = clear[:, 0]
  reach_left = jnp.cumprod(path[n + 1:]) > 0                                   # offsets > 0
  reach_right = jnp.cumprod(path[:n][::-1]) > 0                                # offsets < 0
  dist = offsets[n + 1:]
  return dict(
      free=tube[n],
      blocked_at=jnp.min(jnp.where(clear[n], jnp.inf, ahead)),
      gap_left=jnp.min(jnp.where(tube[n + 1:] & reach_left, dist, jnp.inf)),
      gap_right=jnp.min(jnp.where(tube[:n][::-1] & reach_right, dist, jnp.inf)))


def manoeuvre(env: Env, state: EnvState, prims, crash: jnp.ndarray) -> jnp.ndarray:
  """(4,) the command the pilot wants now: vx, vy, vz (m/s, heading frame), yaw rate (rad/s).

  crash: (A,) whether each action's rollout hits something (birds included) soon.
  """
  ecfg = env.cfg.expert
  table = np.asarray(env.actions)
  vmax = _limits(table)
  ahead = int(np.argmax(table[:, 0]))
  lefts, rights = int(np.argmax(table[:, 1])), int(np.argmin(table[:, 1]))
  ups, downs = int(np.argmax(table[:, 2])), int(np.argmin(table[:, 2]))

  victim = env.victim_vector(state)
  # Bearing from the heading the controller is turning to, not the lagging actual one:
  # stopping on the actual heading overshoots by the lag and the turns oscillate.
  yaw = tf.quat_yaw(state.data.qpos[3:7])
  bearing = tf.wrap_angle(jnp.arctan2(victim[1], victim[0]) + yaw - state.yaw_ref)
  horizontal = jnp.linalg.norm(victim[:2])
  height_error = victim[2] + env.cfg.sim.goal_height_m
  prev = jnp.where(state.prev_action >= 0,
                   jnp.asarray(table)[jnp.maximum(state.prev_action, 0)], jnp.zeros(4))

  turn_in = jnp.radians(ecfg.turn_enter_deg)
  turn_out = jnp.radians(ecfg.turn_exit_deg)
  was_turning = jnp.sign(prev[3]) == jnp.sign(bearing)
  turning = ((jnp.abs(bearing) > jnp.where(was_turning, turn_out, turn_in))
             & (horizontal > env.cfg.sim.goal_radius_m))
  was_climbing = jnp.sign(prev[2]) == jnp.sign(height_error)
  climb_ok = jnp.where(height_error > 0, ~crash[ups], ~crash[downs])
  climbing = (jnp.abs(height_error) > jnp.where(was_climbing, ecfg.climb_exit_m,
                                                ecfg.climb_enter_m)) & climb_ok

  tube = corridor(env, state, planner.perceived(env, state, prims, ecfg.pilot_perception)[0])
  prev_side = jnp.sign(prev[1])
  gl, gr = tube["gap_left"], tube["gap_right"]
  # the nearest gap, or the one on the side flown last when it is at most gap_slack_m further
  # (with no gap at all: the side flown last, else toward the victim)
  nearer_left = (gl < gr) | ((gl == gr) & (bearing >= 0))     # ties: toward the victim
  go_left = jnp.where(prev_side > 0, gl <= gr + ecfg.gap_slack_m,
                      jnp.where(prev_side < 0, gl + ecfg.gap_slack_m < gr, nearer_left))
  go_left = jnp.where(ecfg.gap_slack_m > 0, go_left, nearer_left)

  # a strafe the privileged rollout says would hit something: the other gap, else back off
  blocked_side = jnp.where(go_left, crash[lefts], crash[rights])
  other_ok = jnp.where(go_left, ~crash[rights] & jnp.isfinite(gr), ~crash[lefts] & jnp.isfinite(gl))
  go_left = jnp.where(blocked_side & other_ok, ~go_left, go_left)
  retreat = blocked_side & ~other_ok

  zero = jnp.zeros(4)
  cruise = jnp.where(
      tube["free"] & ~crash[ahead], zero.at[0].set(vmax[0]),       # open ahead: fly on
      jnp.where(tube["free"], zero,                                # a bird crossing: let it pass
                jnp.where((tube["blocked_at"] < ecfg.backoff_m) | retreat,   # too close: back off
                          zero.at[0].set(-vmax[0]),
                          zero.at[1].set(jnp.where(go_left, vmax[1], -vmax[1])))))  # to a gap
  climb = zero.at[2].set(jnp.sign(height_error) * vmax[2])
  turn = zero.at[3].set(jnp.sign(bearing) * vmax[3])
  return jnp.where(turning, turn, jnp.where(climbing, climb, cruise))


def scores(env: Env, state: EnvState) -> jnp.ndarray:
  """(A,) score of every action from this state (higher is better)."""
  ecfg = env.cfg.expert
  prims = planner.nearby(env, state)
  _, _, _, clear, crash = planner.rollout_clearance(env, state, prims)
  want = manoeuvre(env, state, prims, crash)
  table = np.asarray(env.actions)
  scale = jnp.asarray(_limits(table))
  similarity = -jnp.sum(jnp.square((jnp.asarray(table) - want) / scale), axis=1)
  margin = jnp.clip(jnp.min(clear, axis=1), -1.0, 1.0)
  return similarity - ecfg.collision_penalty * crash + 1e-3 * margin
