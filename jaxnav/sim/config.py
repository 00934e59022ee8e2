"""The `sim` config section: how the drone moves (a ~1 kg quadrotor stepped with mjx.step), and its actions."""

from __future__ import annotations

import math

import ml_collections
import numpy as np

from jaxnav.schema import POSITIVE, Field, MinMax, Num, Section

ACTION_FIELDS = ("vx_mps", "vy_mps", "vz_mps", "yaw_rate_dps")


def _action(vx=0.0, vy=0.0, vz=0.0, yaw=0.0) -> ml_collections.ConfigDict:
  return ml_collections.ConfigDict(
      dict(vx_mps=float(vx), vy_mps=float(vy), vz_mps=float(vz), yaw_rate_dps=float(yaw)))


def default_actions(speed_mps: float = 3.0, climb_mps: float = 1.0,
                    yaw_dps: float = 60.0) -> ml_collections.ConfigDict:
  """The paper's 9 actions as body-frame velocity and yaw-rate commands (in order)."""
  return ml_collections.ConfigDict(dict(
      hover=_action(),
      forward=_action(vx=speed_mps),
      backward=_action(vx=-speed_mps),
      left=_action(vy=speed_mps),
      right=_action(vy=-speed_mps),
      up=_action(vz=climb_mps),
      down=_action(vz=-climb_mps),
      yaw_left=_action(yaw=yaw_dps),
      yaw_right=_action(yaw=-yaw_dps),
  ))


def action_names(sim_cfg) -> list[str]:
  """The action names in label order."""
  return list(sim_cfg.actions.keys())


def action_table(sim_cfg) -> np.ndarray:
  """(num_actions, 4) float32: vx, vy, vz (m/s, heading frame), yaw rate (rad/s), label order."""
  rows = [[a.vx_mps, a.vy_mps, a.vz_mps, math.radians(a.yaw_rate_dps)]
          for a in sim_cfg.actions.values()]
  return np.asarray(rows, np.float32)


def _check_actions(cfg) -> list[str]:
  actions = cfg.sim.actions
  if not isinstance(actions, ml_collections.ConfigDict) or len(actions) < 2:
    return ["sim.actions must be a table of at least 2 actions: name -> "
            f"{{{', '.join(ACTION_FIELDS)}}}"]
  errors = []
  for name, entry in actions.items():
    fields = set(entry.keys()) if isinstance(entry, ml_collections.ConfigDict) else set()
    missing = [f for f in ACTION_FIELDS if f not in fields]
    extra = sorted(fields - set(ACTION_FIELDS))
    if missing:
      errors.append(f"sim.actions.{name} is missing field(s) {missing}; every action needs "
                    f"{list(ACTION_FIELDS)}")
    if extra:
      errors.append(f"sim.actions.{name} has unknown field(s) {extra}")
    for f in ACTION_FIELDS:
      if f in fields and not isinstance(entry[f], (int, float)):
        errors.append(f"sim.actions.{name}.{f} must be a number, got {entry[f]!r}")
  return errors


def _check_rates(cfg) -> list[str]:
  s, errors = cfg.sim, []
  ratio = s.control_dt_s / s.physics_dt_s
  if abs(ratio - round(ratio)) >= 1e-6 or round(ratio) < 1:
    errors.append(f"sim.control_dt_s = {s.control_dt_s!r}: must be a whole multiple of "
                  f"sim.physics_dt_s ({s.physics_dt_s!r})")
  hover_thrust = s.mass_kg * 9.81 / 4
  if s.max_rotor_thrust_n <= 1.2 * hover_thrust:
    errors.append(f"sim.max_rotor_thrust_n = {s.max_rotor_thrust_n!r}: must exceed 1.2 x hover "
                  f"thrust per rotor ({1.2 * hover_thrust:.2f} N) to fly")
  return errors


SIM = Section("sim", "how the drone moves: a ~1 kg quadrotor stepped with mjx.step", (
    Field("physics_dt_s", 0.01, "physics step", POSITIVE),
    Field("control_dt_s", 0.1, "one frame and one action per control step", POSITIVE),
    Field("mass_kg", 1.0, "drone mass", POSITIVE),
    Field("arm_length_m", 0.17, "centre to rotor", POSITIVE),
    Field("max_rotor_thrust_n", 6.0, "per rotor; thrust-to-weight ~2.4", POSITIVE),
    Field("yaw_torque_per_thrust_m", 0.016, "rotor drag-torque coefficient", Num(0)),
    Field("collision_radius_m", 0.25, "sphere around the drone for clearance tests", POSITIVE),
    Field("start_height_m", (1.5, 5.0), "start height ~ U(min, max)", MinMax(0)),
    Field("goal_height_m", 2.0, "the drone flies to this height above a victim", Num()),
    Field("goal_radius_m", 2.0, "a victim is reached this close to that point", POSITIVE),
    Field("max_tilt_deg", 30.0, "attitude limit", Num(0, 90, open_lo=True, open_hi=True)),
    Field("vel_gain", 4.0, "1/s, velocity loop", POSITIVE),
    Field("att_freq_hz", 3.0, "attitude loop natural frequency (critically damped)", POSITIVE),
    Field("actions", default_actions, "name -> body-frame command {vx_mps, vy_mps, vz_mps, "
          "yaw_rate_dps}; the order gives the label ids", free_form=True),
), checks=(_check_actions, _check_rates))
