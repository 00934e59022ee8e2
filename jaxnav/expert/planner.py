"""Privileged scripted expert: scores every action by rolling it forward against the predicted scene.

Two stages, both privileged (all obstacles, birds with their velocities, the victim):

1. Sub-goal. Fan out `directions` horizontal headings from the drone, march each
   until the clearance drops below `safe_distance_m`, and pick the heading that
   makes the most progress toward the goal (ties lean toward the current heading).
   If the goal itself lies within the free run the sub-goal is the goal.
2. Action. Roll out every action held for `horizon_s` (first-order velocity
   response; birds extrapolated straight on at their current velocity, or along their
   current turn with `bird_prediction = "turning"`) and score

     progress_weight * (distance to the sub-goal removed) / (max_speed * horizon)
   + heading_weight * max_t cos(bearing of the sub-goal)
   - clearance_weight * max_t(exp(-t / safety_time) (1 - clearance / safe_distance)_+^2)
   - collision_penalty * [any clearance < 0 before crash_horizon]
   - blind_motion_weight * (|vy| + max(-vx, 0)) / max_speed
   + switch_bonus * [action == the action flown last step]

The last term is a pilot's hysteresis: without it the argmax chatters between
"forward" and "yaw" at every decision threshold. The action flown last is visible in
the frame sequence (the motion), so the labels stay learnable from what the drone sees.
The label of a frame is the argmax (first index on ties) from that exact state, so
labels are a deterministic function of the drone's own state and scene.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxnav.sim import birds as B
from jaxnav.sim import collision
from jaxnav import transforms as tf
from jaxnav.sim.env import Env, EnvState


def rollouts(env: Env, state: EnvState) -> tuple[jnp.ndarray, jnp.ndarray]:
  """Positions (A, K, 3) and headings (A, K) of every action held at times dt..horizon."""
  ecfg = env.cfg.expert
  k = int(round(ecfg.horizon_s / ecfg.rollout_dt_s))
  dt = ecfg.rollout_dt_s
  table = env.actions                                               # (A, 4)
  pos0 = state.data.qpos[:3]
  vel0 = state.data.qvel[:3]
  yaw0 = tf.quat_yaw(state.data.qpos[3:7])
  yaw = yaw0 + table[:, 3:4] * dt * jnp.arange(1, k + 1)            # (A, K)
  c, s = jnp.cos(yaw), jnp.sin(yaw)
  vx, vy = table[:, 0:1], table[:, 1:2]
  v_cmd = jnp.stack([c * vx - s * vy, s * vx + c * vy,
                     jnp.broadcast_to(table[:, 2:3], yaw.shape)], -1)  # (A, K, 3) world frame
  decay = jnp.exp(-dt * jnp.arange(1, k + 1) / ecfg.response_time_s)[None, :, None]
  v = v_cmd + (vel0[None, None] - v_cmd[:, :1]) * decay
  return pos0 + jnp.cumsum(v * dt, axis=1), yaw


def clearance(env: Env, prims, birds, points: jnp.ndarray, times: jnp.ndarray) -> jnp.ndarray:
  """Clearance (m) of the drone sphere at points (..., 3) reached at `times` to the scene
  (times broadcast against points.shape[:-1], as in `bird_clearance`)."""
  return jnp.minimum(scenery_clearance(env, prims, points), bird_clearance(env, birds, points, times))


def scenery_clearance(env: Env, prims, points: jnp.ndarray) -> jnp.ndarray:
  """Clearance (m) of the drone sphere at points (..., 3) to the static primitives `prims`."""
  static = collision.obstacle_clearance(prims, points.reshape(-1, 3)).reshape(points.shape[:-1])
  return static - env.cfg.sim.collision_radius_m


def bird_clearance(env: Env, birds, points: jnp.ndarray, times: jnp.ndarray) -> jnp.ndarray:
  """Clearance (m) of the drone sphere at points (..., 3) reached at times (broadcast against
  points.shape[:-1] from the right, e.g. one (K,) row of rollout times for every action) to
  the birds, each predicted by `expert.bird_prediction` (sim/birds.py `predict`) once per
  time and grown by `expert.bird_margin_m` (inf: no birds)."""
  if not birds.pos.shape[0]:
    return jnp.full(points.shape[:-1], jnp.inf)
  future = B.predict(birds, times.reshape(-1), env.cfg.expert.bird_prediction == "turning")
  future = future.reshape(times.shape + birds.pos.shape)                       # (*times, B, 3)
  gap = jnp.min(collision.distance(points[..., None, :], future) - birds.radius, axis=-1)
  return gap - env.cfg.expert.bird_margin_m - env.cfg.sim.collision_radius_m


def rollout_clearance(env: Env, state: EnvState, prims):
  """Every held action's rollout against the scene (birds extrapolated).

  Returns positions (A, K, 3), headings (A, K), times (K,), clearances (A, K) to the scene,
  the birds' share of them (A, K; `bird_clearance`) and crash (A,): a contact predicted
  within `crash_horizon_s`.
  """
  ecfg = env.cfg.expert
  pos, yaw = rollouts(env, state)
  num_a, k, _ = pos.shape
  t = ecfg.rollout_dt_s * jnp.arange(1, k + 1)
  birds = bird_clearance(env, state.birds, pos, t)
  clear = jnp.minimum(scenery_clearance(env, prims, pos), birds)
  crash = jnp.any((clear < 0.0) & (t <= ecfg.crash_horizon_s + 1e-6), axis=1)
  return pos, yaw, t, clear, birds, crash


def subgoal(env: Env, state: EnvState, prims=None) -> jnp.ndarray:
  """The privileged sub-goal (3,): the goal, or the end of the best free run toward it."""
  ecfg = env.cfg.expert
  prims = prims if prims is not None else nearby(env, state)
  pos0 = state.data.qpos[:3]
  goal = env.goal(state)
  yaw0 = tf.quat_yaw(state.data.qpos[3:7])
  theta = yaw0 + jnp.linspace(-jnp.pi, jnp.pi, ecfg.directions, endpoint=False)   # (D,)
  step = ecfg.lookahead_m / ecfg.lookahead_samples
  dist = step * jnp.arange(1, ecfg.lookahead_samples + 1)                           # (S,)
  z = jnp.full_like(dist, pos0[2])
  u = jnp.stack([jnp.cos(theta), jnp.sin(theta)], -1)                              # (D, 2)
  pts = jnp.concatenate([pos0[None, None, :2] + dist[None, :, None] * u[:, None],
                         jnp.broadcast_to(z, (ecfg.directions, dist.shape[0]))[..., None]], -1)
  speed = float(np.max(np.linalg.norm(np.asarray(env.actions)[:, :3], axis=-1)))
  clear = clearance(env, prims, state.birds, pts, dist / speed)                # (D, S)
  blocked = clear < ecfg.free_margin_m
  free = jnp.where(jnp.any(blocked, axis=1), dist[jnp.argmax(blocked, axis=1)] - step,
                   ecfg.lookahead_m)                                                 # (D,)
  to_goal = goal[:2] - pos0[:2]
  d_goal = jnp.linalg.norm(to_goal)
  goal_dir = jnp.arctan2(to_goal[1], to_goal[0])
  value = jnp.minimum(free, d_goal) * jnp.cos(theta - goal_dir) + 0.5 * jnp.cos(theta - yaw0)
  best = jnp.argmax(value)
  ahead = pos0[:2] + free[best] * u[best]
  clear_path = free[best] >= d_goal * jnp.cos(theta[best] - goal_dir) - 1e-3
  direct = jnp.abs(tf.wrap_angle(theta[best] - goal_dir)) < jnp.pi / ecfg.directions + 1e-6
  xy = jnp.where(clear_path & direct, goal[:2], ahead)
  return jnp.concatenate([xy, goal[2:]])


def perceived(env: Env, state: EnvState, prims, perception: str | None = None):
  """With perception (default expert.perception) "camera": what the camera frustum (or the
  proximity bubble) holds, exact geometry but nothing behind or beside the drone; other
  primitives and birds are moved out of the way. "privileged": everything."""
  ecfg = env.cfg.expert
  if (perception or ecfg.perception) == "privileged":
    return prims, state.birds
  cam_pos = state.data.cam_xpos[env.camera_id]
  cam_mat = state.data.cam_xmat[env.camera_id].reshape(3, 3)
  tan_y = np.tan(np.radians(env.cfg.camera.fovy_deg) / 2)
  tan_x = tan_y * env.cfg.camera.width / env.cfg.camera.height
  sec_x, sec_y = np.sqrt(1 + tan_x ** 2), np.sqrt(1 + tan_y ** 2)

  def known(pos, radius):
    v = (pos - cam_pos) @ cam_mat                    # camera frame, looking along -z
    depth = -v[..., 2]
    dist = jnp.linalg.norm(pos - state.data.qpos[:3], axis=-1)
    in_view = ((depth + radius > 0) & (jnp.linalg.norm(v, axis=-1) - radius < env.cfg.camera.max_range_m)
               & (jnp.abs(v[..., 0]) - radius * sec_x <= depth * tan_x)
               & (jnp.abs(v[..., 1]) - radius * sec_y <= depth * tan_y))
    return in_view | (dist - radius < ecfg.proximity_m)

  def hide(pos, radius):
    return jnp.where(known(pos, radius)[..., None], pos, pos + 1e5)

  rb = collision.bounding_radius(prims)
  prims = prims.replace(sphere_pos=hide(prims.sphere_pos, rb["sphere"]),
                        ellipsoid_pos=hide(prims.ellipsoid_pos, rb["ellipsoid"]),
                        capsule_pos=hide(prims.capsule_pos, rb["capsule"]),
                        box_pos=hide(prims.box_pos, rb["box"]))
  birds = state.birds.replace(pos=hide(state.birds.pos, state.birds.radius))
  return prims, birds


def nearby(env: Env, state: EnvState):
  return collision.nearest(state.obstacles, state.data.qpos[:3], tuple(env.cfg.expert.nearest))


def scores(env: Env, state: EnvState) -> jnp.ndarray:
  """(A,) score of every action from this state (higher is better)."""
  ecfg = env.cfg.expert
  prims, birds = perceived(env, state, nearby(env, state))
  state = state.replace(birds=birds)
  target = subgoal(env, state, prims)
  pos, yaw, t, clear, _, crash = rollout_clearance(env, state, prims)
  num_a = pos.shape[0]

  pos0 = state.data.qpos[:3]
  table = np.asarray(env.actions)
  max_speed = float(np.max(np.linalg.norm(table[:, :3], axis=-1)))
  progress = jnp.linalg.norm(pos0 - target) - jnp.linalg.norm(pos[:, -1] - target, axis=-1)
  progress = progress / (max_speed * ecfg.horizon_s)
  to_target = target[None, None, :2] - pos[..., :2]
  bearing = jnp.arctan2(to_target[..., 1], to_target[..., 0]) - yaw
  heading = jnp.max(jnp.cos(bearing), axis=1)
  fade = jnp.exp(-t / ecfg.safety_time_s)
  safety = jnp.max(fade * jnp.square(jnp.maximum(1.0 - clear / ecfg.safe_distance_m, 0.0)), axis=1)
  blind = jnp.asarray((np.abs(table[:, 1]) + np.maximum(-table[:, 0], 0.0)) / max_speed)
  repeat = jnp.arange(num_a) == state.prev_action
  return (ecfg.progress_weight * progress + ecfg.heading_weight * heading
          - ecfg.clearance_weight * safety - ecfg.collision_penalty * crash
          - ecfg.blind_motion_weight * blind + ecfg.switch_bonus * repeat)
