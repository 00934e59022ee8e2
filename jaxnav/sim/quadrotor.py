"""The quadrotor: MJCF body (free joint, four rotor thrust motors, depth camera) and its mixer."""

from __future__ import annotations

import math

import numpy as np

# Rotors in X configuration: (x, y) direction in the body frame and spin sign
# (+1: reaction torque about +z per newton of thrust).
_ROTORS = ((1, 1, -1), (-1, 1, 1), (-1, -1, -1), (1, -1, 1))
INERTIA = (0.0082, 0.0082, 0.0149)  # kg m^2 for a ~1 kg, 0.35 m quadrotor
CAMERA_OFFSET_M = (0.1, 0.0, 0.0)   # camera on the nose, looking along body +x


def rotor_positions(arm_length_m: float) -> np.ndarray:
  a = arm_length_m / math.sqrt(2)
  return np.array([[sx * a, sy * a, 0.0] for sx, sy, _ in _ROTORS])


def mixer(sim_cfg) -> np.ndarray:
  """(4, 4) matrix mapping [thrust N, tau_x, tau_y, tau_z N m] to the four rotor thrusts."""
  pos = rotor_positions(sim_cfg.arm_length_m)
  k = sim_cfg.yaw_torque_per_thrust_m
  # Thrust f_i along body z at (x_i, y_i) gives torque (y_i f_i, -x_i f_i, s_i k f_i).
  alloc = np.stack([np.ones(4), pos[:, 1], -pos[:, 0],
                    np.array([s for *_, s in _ROTORS], float) * k])
  return np.linalg.inv(alloc)


def _f(*v) -> str:
  return " ".join(f"{x:.9g}" for x in v)


def body_xml(sim_cfg, camera_cfg) -> str:
  """The drone body, to be placed in the worldbody. Visual geoms only (group 3)."""
  arm = rotor_positions(sim_cfg.arm_length_m)
  lines = [
      '<body name="drone" pos="0 0 2">',
      '  <freejoint name="drone_root"/>',
      f'  <inertial pos="0 0 0" mass="{sim_cfg.mass_kg:.9g}" diaginertia="{_f(*INERTIA)}"/>',
      '  <geom name="drone_core" type="box" size="0.08 0.06 0.025" group="3" rgba=".15 .15 .15 1"/>',
  ]
  for i, p in enumerate(arm):
    lines.append(f'  <geom name="drone_arm_{i}" type="capsule" size="0.012" fromto="0 0 0 {_f(*p)}" '
                 'group="3" rgba=".3 .3 .3 1"/>')
    lines.append(f'  <geom name="drone_prop_{i}" type="cylinder" size="0.07 0.005" '
                 f'pos="{_f(p[0], p[1], 0.02)}" group="3" rgba=".8 .8 .9 .6"/>')
    lines.append(f'  <site name="rotor_{i}" pos="{_f(*p)}" size="0.02"/>')
  # MuJoCo cameras look along their -z axis; xyaxes puts image right = body -y, up = body +z.
  lines.append(f'  <camera name="depth" pos="{_f(*CAMERA_OFFSET_M)}" xyaxes="0 -1 0 0 0 1" '
               f'fovy="{camera_cfg.fovy_deg:.9g}" resolution="{camera_cfg.width} {camera_cfg.height}"/>')
  lines.append('</body>')
  return "\n".join(lines)


def actuator_xml(sim_cfg) -> str:
  k = sim_cfg.yaw_torque_per_thrust_m
  return "\n".join(
      f'<motor name="rotor_{i}" site="rotor_{i}" gear="0 0 1 0 0 {s * k:.9g}" '
      f'ctrllimited="true" ctrlrange="0 {sim_cfg.max_rotor_thrust_n:.9g}"/>'
      for i, (*_, s) in enumerate(_ROTORS))
