"""Cascaded quadrotor controller: discrete action -> velocity command -> attitude -> rotor thrusts.

This is the paper's future-work item "map discrete actions to low-level control
signals": a velocity loop produces a desired thrust vector, a geometric attitude
controller on SO(3) (Lee et al., 2010) produces body torques, and the mixer turns
thrust and torques into four rotor thrusts.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav.sim import quadrotor
from jaxnav import transforms as tf

GRAVITY = 9.81


@struct.dataclass
class ControlParams:
  mass: float = struct.field(pytree_node=False)
  inertia: tuple = struct.field(pytree_node=False)
  vel_gain: float = struct.field(pytree_node=False)
  att_kp: float = struct.field(pytree_node=False)    # 1/s^2
  att_kd: float = struct.field(pytree_node=False)    # 1/s
  max_tilt: float = struct.field(pytree_node=False)  # rad
  max_thrust: float = struct.field(pytree_node=False)
  yaw_coeff: float = struct.field(pytree_node=False)   # rotor drag torque per newton, m
  mixer: np.ndarray = struct.field(pytree_node=False)

  @classmethod
  def from_config(cls, sim_cfg) -> "ControlParams":
    wn = 2 * math.pi * sim_cfg.att_freq_hz
    return cls(mass=sim_cfg.mass_kg, inertia=quadrotor.INERTIA, vel_gain=sim_cfg.vel_gain,
               att_kp=wn * wn, att_kd=2 * wn, max_tilt=math.radians(sim_cfg.max_tilt_deg),
               max_thrust=sim_cfg.max_rotor_thrust_n, yaw_coeff=sim_cfg.yaw_torque_per_thrust_m,
               mixer=quadrotor.mixer(sim_cfg))


def _vee(m):
  return jnp.array([m[2, 1], m[0, 2], m[1, 0]])


def rotor_thrusts(p: ControlParams, quat, lin_vel, ang_vel_body, yaw_ref, command):
  """Rotor thrusts (4,) in newtons for a command (vx, vy, vz in the heading frame, yaw rate).

  Args:
    quat: body orientation (w, x, y, z); lin_vel: world-frame m/s; ang_vel_body: rad/s;
    yaw_ref: the heading the controller holds (rad), integrated from the yaw-rate command.
  """
  rot = tf.quat_to_mat(quat)
  v_des = tf.rot_z(tf.yaw_of(rot)) @ command[:3]
  acc = p.vel_gain * (v_des - lin_vel)
  # Limit horizontal acceleration so the commanded tilt stays below max_tilt.
  h = acc[:2]
  h_max = GRAVITY * math.tan(p.max_tilt)
  h = h * jnp.minimum(1.0, h_max / jnp.maximum(jnp.linalg.norm(h), 1e-9))
  acc = jnp.concatenate([h, jnp.clip(acc[2:], -0.8 * GRAVITY, GRAVITY)])
  force = p.mass * (acc + jnp.array([0.0, 0.0, GRAVITY]))

  z_des = force / jnp.linalg.norm(force)
  x_c = jnp.array([jnp.cos(yaw_ref), jnp.sin(yaw_ref), 0.0])
  y_des = jnp.cross(z_des, x_c)
  y_des = y_des / jnp.linalg.norm(y_des)
  r_des = jnp.stack([jnp.cross(y_des, z_des), y_des, z_des], axis=1)

  e_rot = 0.5 * _vee(r_des.T @ rot - rot.T @ r_des)
  e_rate = ang_vel_body - jnp.array([0.0, 0.0, command[3]])
  inertia = jnp.asarray(p.inertia)
  torque = inertia * (-p.att_kp * e_rot - p.att_kd * e_rate)
  thrust = jnp.dot(force, rot[:, 2])
  # Yaw authority is small (drag torque ~ 0.016 N m per N): cap the yaw torque to 80% of the
  # rotors' headroom around the collective thrust, so yaw never steals lift or roll/pitch.
  base = thrust / 4
  headroom = jnp.maximum(jnp.minimum(base, p.max_thrust - base), 0.0)
  yaw_max = 0.8 * 4 * p.yaw_coeff * headroom
  torque = torque.at[2].set(jnp.clip(torque[2], -yaw_max, yaw_max))
  rotors = jnp.asarray(p.mixer, jnp.float32) @ jnp.concatenate([thrust[None], torque])
  return jnp.clip(rotors, 0.0, p.max_thrust)
