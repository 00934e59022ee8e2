"""Rotation helpers in MuJoCo's conventions (quaternions are w, x, y, z)."""

import jax.numpy as jnp


def quat_from_axis_angle(axis, angle):
  axis = axis / jnp.maximum(jnp.linalg.norm(axis), 1e-12)
  return jnp.concatenate([jnp.cos(angle / 2)[None], jnp.sin(angle / 2) * axis])


def quat_mul(a, b):
  aw, ax, ay, az = a
  bw, bx, by, bz = b
  return jnp.stack([aw * bw - ax * bx - ay * by - az * bz,
                    aw * bx + ax * bw + ay * bz - az * by,
                    aw * by - ax * bz + ay * bw + az * bx,
                    aw * bz + ax * by - ay * bx + az * bw])


def quat_to_mat(q):
  """Rotation matrix whose columns are the body axes in the world frame."""
  w, x, y, z = q / jnp.linalg.norm(q)
  return jnp.array([
      [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
  ])


def yaw_of(mat):
  return jnp.arctan2(mat[1, 0], mat[0, 0])


def quat_yaw(q):
  """Heading (rad) of a wxyz quaternion: the yaw of its rotation matrix."""
  return yaw_of(quat_to_mat(q))


def rot_z(yaw):
  c, s = jnp.cos(yaw), jnp.sin(yaw)
  z, o = jnp.zeros_like(yaw), jnp.ones_like(yaw)
  return jnp.array([[c, -s, z], [s, c, z], [z, z, o]])


def wrap_angle(a):
  return (a + jnp.pi) % (2 * jnp.pi) - jnp.pi


def heading_odometry(q, vel, ang_vel):
  """(6,) what a state estimator (VIO + IMU) reports, in the heading frame (x forward, y left,
  z up; yaw only, like the victim vector): velocity (m/s) from a world-frame `vel`, then
  angular velocity (rad/s) from a body-frame `ang_vel` (MuJoCo's free-joint qvel layout)."""
  to_heading = rot_z(quat_yaw(q)).T
  return jnp.concatenate([to_heading @ vel, to_heading @ (quat_to_mat(q) @ ang_vel)])
