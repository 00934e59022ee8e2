"""The config schema of jaxnav: every field, its default and its unit, plus validation.

`defaults()` is the single source of truth. Config files in `configs/` start from it
and change a few fields; `validate()` rejects unknown fields and impossible values
with a message naming the field, before any compute starts.
"""

from __future__ import annotations

import difflib
import importlib.util
import json
import math
import pathlib
from typing import Any

import ml_collections

ACTION_FIELDS = ("vx_mps", "vy_mps", "vz_mps", "yaw_rate_dps")


class ConfigError(ValueError):
  """A user-fixable problem with a config (unknown field, impossible value)."""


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


def defaults() -> ml_collections.ConfigDict:
  """Every config field of jaxnav with its default value."""
  c = ml_collections.ConfigDict()
  c.seed = 0

  # --- what the world is: 540 objects, birds included, as in the paper ---
  c.scene = ml_collections.ConfigDict()
  c.scene.area_m = 50.0                  # square side of the site, centred on the origin
  c.scene.num_trees = 70                 # trunk capsule + canopy ellipsoid each
  c.scene.num_fallen_trees = 20          # capsules lying on the ground
  c.scene.num_rocks = 100                # half boxes, half ellipsoids
  c.scene.num_rubble = 60                # boxes, random orientation
  c.scene.num_bushes = 100               # spheres on the ground
  c.scene.num_foliage = 100              # ellipsoids at trunk height (hanging branches)
  c.scene.num_birds = 20                 # mocap spheres with random smooth paths
  c.scene.tilted_tree_fraction = 0.25    # of standing trees, tilted 10-35 deg
  c.scene.bird_speed_mps = (1.5, 4.5)    # U(min, max)
  c.scene.bird_turn_rate_dps = 90.0      # std of the random-walk heading rate
  c.scene.bird_height_m = (1.0, 6.0)
  c.scene.bird_crossing_fraction = 0.4   # birds launched across the drone's path
  c.scene.victim_distance_m = (13.0, 20.0)   # start-to-victim, beyond the 12 m camera range
  c.scene.victim_height_m = (0.0, 3.0)   # U(min, max) above ground: victims on debris heaps
  c.scene.victims_per_episode = 4        # a reached victim is replaced by the next
  c.scene.keepout_m = 2.0                # free radius around the start and every victim
  c.scene.birds_keep_out = True          # no bird starts within keepout_m of the start either (before
                                         # session 11 one could start inside the drone)

  # --- how the drone moves: a ~1 kg quadrotor stepped with mjx.step ---
  c.sim = ml_collections.ConfigDict()
  c.sim.physics_dt_s = 0.01
  c.sim.control_dt_s = 0.1               # one frame and one action per control step
  c.sim.mass_kg = 1.0
  c.sim.arm_length_m = 0.17
  c.sim.max_rotor_thrust_n = 6.0         # thrust-to-weight ~2.4
  c.sim.yaw_torque_per_thrust_m = 0.016  # rotor drag-torque coefficient
  c.sim.collision_radius_m = 0.25        # sphere around the drone for clearance tests
  c.sim.start_height_m = (1.5, 5.0)
  c.sim.goal_height_m = 2.0              # the expert flies to this height above a victim
  c.sim.goal_radius_m = 2.0              # reached when this close to that point
  c.sim.max_tilt_deg = 30.0
  c.sim.vel_gain = 4.0                   # 1/s, velocity loop
  c.sim.att_freq_hz = 3.0                # attitude loop natural frequency (critically damped)
  c.sim.actions = default_actions()      # name -> body-frame command; order = label ids

  # --- what it sees ---
  c.camera = ml_collections.ConfigDict()
  c.camera.width = 64
  c.camera.height = 64
  c.camera.fovy_deg = 60.0
  c.camera.max_range_m = 12.0            # no return beyond this (stored as 0 mm)
  c.camera.candidates = (20, 32, 24, 24)  # culled geoms kept per frame: sphere, ellipsoid, capsule, box
                                         # (max in view over 3,208 frames: 16, 25, 22, 14)

  # --- what it should do: privileged scripted expert ---
  c.expert = ml_collections.ConfigDict()
  c.expert.policy = "pilot"              # "pilot": one manoeuvre at a time (jaxnav/expert/pilot.py);
                                         # "planner": sub-goal search + scored rollouts
  c.expert.turn_enter_deg = 20.0         # pilot: yaw toward the victim beyond this bearing ...
  c.expert.turn_exit_deg = 4.0           # ... until it is below this
  c.expert.climb_enter_m = 0.5           # pilot: climb/descend beyond this height error ...
  c.expert.climb_exit_m = 0.15           # ... until it is below this
  c.expert.pilot_perception = "camera"   # pilot: what its tube and gap tests see ("camera": the
                                         # frustum + proximity bubble; safety stays privileged)
  c.expert.tube_length_m = 3.0           # pilot: fly forward while this much straight ahead is open
  c.expert.gap_depth_m = 5.0             # pilot: a gap is a tube open this far (no dead-end pockets)
  c.expert.gap_search_m = 5.0            # pilot: how far to each side to look for a gap
  c.expert.gap_step_m = 0.25
  c.expert.backoff_m = 1.2              # pilot: back off when the scenery ahead is this close
  c.expert.vertical_search_m = 2.0       # pilot: how far up and down to look for a gap (under foliage, over rocks)
  c.expert.horizon_s = 1.5               # each scored action is held this long
  c.expert.directions = 16               # headings fanned out to find the sub-goal
  c.expert.lookahead_m = 8.0             # how far each heading is marched
  c.expert.lookahead_samples = 10
  c.expert.free_margin_m = 0.5           # a heading is blocked where clearance drops below this
  c.expert.rollout_dt_s = 0.1
  c.expert.response_time_s = 0.3         # first-order lag assumed for the velocity response
  c.expert.safe_distance_m = 1.0         # clearance below this is penalised
  c.expert.safety_time_s = 0.6           # the penalty fades as exp(-t / this): the expert replans
  c.expert.crash_horizon_s = 0.8         # predicted contacts count as crashes up to here (~stopping time)
  c.expert.bird_margin_m = 0.6           # birds look this much bigger to the expert (unpredictable)
  c.expert.bird_prediction = "straight"  # how the expert predicts a bird: "straight" on at its velocity, or
                                         # "turning" on along its current turn (sim/birds.py `predict`): with the
                                         # map and bird_margin_m=0.3, bird collisions 2.7% -> 1.0% and success
                                         # 91.5% -> 94.6% of 1,000 episodes (results.md, session 11)
  c.expert.bird_resume_m = 1.0           # pilot: a bird wait ends once forward misses the birds by this much
  c.expert.route_cell_m = 0.0            # pilot: cell (m) of a cost-to-go map of the site; 0: no map, aim at the
                                         # victim. 0.5 flies better (success 85.6% -> 93.9%) but its turns toward
                                         # unseen corners are harder to learn (CPU val F1 0.798 -> 0.724; results.md)
  c.expert.route_margin_m = 0.5          # pilot: clearance the map's routes keep to the scenery
  c.expert.escape_by_room = False        # pilot: every action about to hit something: keep the most room (with
                                         # the map: bird collisions 5.6% -> 3.9%; without it, no gain)
  c.expert.progress_weight = 1.0
  c.expert.heading_weight = 3.0
  c.expert.clearance_weight = 4.0
  c.expert.collision_penalty = 50.0
  c.expert.blind_motion_weight = 0.3     # cost of moving where the camera does not look
  c.expert.perception = "privileged"     # "privileged": every obstacle and bird; "camera": only
                                         # those in the camera frustum or within proximity_m
  c.expert.proximity_m = 1.0             # always-known bubble around the drone ("camera" mode)
  c.expert.switch_bonus = 0.3            # hysteresis: bonus for keeping the action flown last
  c.expert.nearest = (16, 24, 16, 16)    # obstacles considered per step: sphere, ellipsoid, capsule, box
  c.expert.action_noise_prob = 0.1       # fly a random other action, label the expert's
  c.expert.memory = "flown"              # what the expert's hysteresis remembers: "flown" (the action
                                         # flown last, a perturbation included: what the model sees) or
                                         # "plan" (its own last choice: a perturbation is a disturbance)

  # --- what is stored ---
  c.data = ml_collections.ConfigDict()
  c.data.num_episodes = 30               # 30 x 195 = 5,850 frames, the paper's dataset size
  c.data.steps_per_episode = 195         # 19.5 s of flight
  c.data.worlds_per_batch = 30           # worlds stepped in parallel (one shard per batch)
  c.data.split_fractions = (0.7, 0.2, 0.1)   # train / val / test, by episode
  c.data.min_episode_frames = 10         # shorter episodes (early crash) are dropped

  # --- what learns: DroneActionNet (fields documented in jaxnav/models/net.py) ---
  from jaxnav.models import default_model_config  # pylint: disable=import-outside-toplevel
  c.model = default_model_config()

  # --- how it learns (owned by jaxnav/training; fields documented there) ---
  c.train = ml_collections.ConfigDict()
  c.train.seq_len = 10                   # T frames per sample (1 = CNN-only ablation)
  c.train.batch_size = 32
  c.train.eval_batch_size = 256          # windows per validation/evaluation forward pass
  c.train.learning_rate = 1e-3           # Adam's (peak) learning rate
  c.train.lr_schedule = "constant"       # "constant" | "cosine" (to 5% over train.epochs)
  c.train.epochs = 20
  c.train.class_balance = "weights"      # "none" | "weights" (inverse-frequency CE) | "sampling"
                                         # | "logit_adjust" (log prior added to the logits in the loss)
  c.train.logit_adjust_tau = 1.0         # "logit_adjust": the prior's scale (0 = plain CE)
  c.train.change_weight = 1.0            # loss weight of windows whose label differs from the
                                         # action flown last (manoeuvre onsets; 1 = plain)
  c.train.prev_action_dropout = 0.25     # the action flown last is hidden (-1) on this fraction
                                         # of training windows: the model must also read the frames
  c.train.mirror_prob = 0.0              # windows flipped left-right (frames, victim dy, actions
                                         # mirrored): the mirror world, where the expert mirrors too
  c.train.teacher = "expert"             # whose labels every split is learned and scored on:
                                         # "expert" (stored) | "rules" (the rule-based pilot's on each
                                         # stored frame: sees only what the model sees; results.md)
  c.train.label_noise = 0.0              # fraction of training labels corrupted
  c.train.label_noise_mode = "random"    # "random" | "target_motion" (the paper's labelling)
  c.train.seed = 0                       # model init, dropout, data order, label noise
  c.train.device_data_max_mb = 4096      # a split larger than this stays in its memory-mapped
                                         # shards and its batches are gathered on the host ...
  c.train.prefetch_batches = 4           # ... this many ahead of the step, each by its own thread
  c.train.data_parallel = True           # split each batch over every device (jax.devices()); the
                                         # batch sizes must then divide by their count (1 device: no-op)
  c.train.checkpoint_every_epochs = 1    # latest checkpoint cadence (best is kept on every gain)

  # --- DAgger after training (`python -m jaxnav.dagger`; jaxnav/training/dagger.py) ---
  c.dagger = ml_collections.ConfigDict()
  c.dagger.rounds = 3                    # each: the model flies the train scenes, the expert labels them
  c.dagger.episodes = 0                  # train scenes flown per round (0: all of them)
  c.dagger.expert_prob = 0.0             # each step flies the expert's label instead with this probability
                                         # (0.5 on the CPU default: 57% of unseen scenes reached, 0: 73.5%)
  c.dagger.epochs = 2                    # epochs per round over all the frames so far (warm start)
  c.dagger.teacher = "same"              # whose labels the rounds learn: "same" (train.teacher's),
                                         # "expert" or "rules" (e.g. round 0 from the rules, then the expert)
  c.dagger.fly_split = "val"             # whose scenes score every round in closed loop: "val", "test",
                                         # "unseen" (200 scenes in no split) or "none"
  return c


# ------------------------------------------------------------------------ validation


def _flat(cfg: Any, prefix: str = "") -> dict[str, Any]:
  out = {}
  for k, v in cfg.items():
    name = f"{prefix}{k}"
    if isinstance(v, ml_collections.ConfigDict):
      out.update(_flat(v, name + "."))
    else:
      out[name] = v
  return out


def flat_fields(cfg: ml_collections.ConfigDict) -> dict[str, Any]:
  """{'section.field': value} of every leaf field of cfg (the names `--config.` overrides use)."""
  return _flat(cfg)


def _unknown_fields(cfg: ml_collections.ConfigDict, ref: ml_collections.ConfigDict,
                    prefix: str = "") -> list[str]:
  errors = []
  for k, v in cfg.items():
    name = f"{prefix}{k}"
    if name == "sim.actions":
      continue  # free-form table, checked by _check_actions
    if k not in ref:
      near = difflib.get_close_matches(k, list(ref.keys()), n=1)
      hint = f" (did you mean '{prefix}{near[0]}'?)" if near else ""
      errors.append(f"unknown config field '{name}'{hint}")
    elif isinstance(v, ml_collections.ConfigDict) and isinstance(ref[k], ml_collections.ConfigDict):
      errors.extend(_unknown_fields(v, ref[k], name + "."))
  return errors


def _check_actions(actions: Any) -> list[str]:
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


def _range_ok(v: Any) -> bool:
  return (isinstance(v, (tuple, list)) and len(v) == 2
          and all(isinstance(x, (int, float)) for x in v) and v[0] <= v[1])


def validate(cfg: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
  """Raises ConfigError listing every bad field; returns cfg unchanged if it is valid."""
  ref = defaults()
  errors = _unknown_fields(cfg, ref)
  if errors:
    raise ConfigError("invalid config:\n  " + "\n  ".join(errors))
  flat = _flat(cfg)

  def need(field: str, ok: bool, what: str):
    if field in flat and not ok:
      errors.append(f"{field} = {flat[field]!r}: {what}")

  def num(field):
    v = flat.get(field)
    return v if isinstance(v, (int, float)) and not isinstance(v, bool) else float("nan")

  for f in [k for k in flat if k.startswith("scene.num_")] + ["scene.victims_per_episode"]:
    need(f, isinstance(flat[f], int) and flat[f] >= 0, "must be an integer >= 0")
  need("scene.victims_per_episode", num("scene.victims_per_episode") >= 1, "must be >= 1")
  for f in ("scene.area_m", "sim.physics_dt_s", "sim.control_dt_s", "sim.mass_kg",
            "sim.arm_length_m", "sim.max_rotor_thrust_n", "sim.collision_radius_m",
            "sim.goal_radius_m", "sim.vel_gain", "sim.att_freq_hz", "camera.max_range_m",
            "expert.horizon_s", "expert.lookahead_m", "expert.safety_time_s", "expert.crash_horizon_s", "expert.free_margin_m", "expert.bird_margin_m", "expert.rollout_dt_s", "expert.response_time_s",
            "expert.safe_distance_m", "expert.turn_enter_deg", "expert.turn_exit_deg",
            "expert.climb_enter_m", "expert.climb_exit_m", "expert.gap_search_m",
            "expert.gap_step_m", "expert.backoff_m", "expert.tube_length_m",
            "expert.vertical_search_m", "expert.gap_depth_m"):
    need(f, num(f) > 0 and math.isfinite(num(f)), "must be a positive number")
  for f in ("scene.bird_speed_mps", "scene.bird_height_m", "scene.victim_distance_m",
            "sim.start_height_m", "scene.victim_height_m"):
    need(f, _range_ok(flat[f]) and flat[f][0] >= 0, "must be a (min, max) pair with 0 <= min <= max")
  for f in ("scene.tilted_tree_fraction", "scene.bird_crossing_fraction",
            "expert.action_noise_prob"):
    need(f, 0.0 <= num(f) <= 1.0, "must be a probability in [0, 1]")
  need("expert.bird_resume_m", 0.0 <= num("expert.bird_resume_m") < math.inf,
       "must be a number >= 0 (0: no hysteresis)")
  cell = num("expert.route_cell_m")
  need("expert.route_cell_m", cell == 0 or (0 < cell < math.inf and num("scene.area_m") <= 1000 * cell),
       "must be 0 (no map) or a cell size (m) giving at most 1000 cells across scene.area_m")
  need("expert.route_margin_m", 0.0 <= num("expert.route_margin_m") < math.inf,
       "must be a number >= 0")
  for f in ("expert.escape_by_room", "scene.birds_keep_out"):
    need(f, isinstance(flat.get(f), bool), "must be True or False")
  need("camera.fovy_deg", 0.0 < num("camera.fovy_deg") < 180.0, "must be in (0, 180) degrees")
  for f in ("camera.width", "camera.height", "data.num_episodes", "data.steps_per_episode",
            "data.worlds_per_batch", "expert.directions", "expert.lookahead_samples"):
    need(f, isinstance(flat[f], int) and flat[f] > 0, "must be an integer > 0")
  for f in ("camera.candidates", "expert.nearest"):
    need(f, isinstance(flat[f], (tuple, list)) and len(flat[f]) == 4
         and all(isinstance(x, int) and x >= 0 for x in flat[f]),
         "must be 4 integers >= 0 (sphere, ellipsoid, capsule, box)")
  need("sim.max_tilt_deg", 0.0 < num("sim.max_tilt_deg") < 90.0, "must be in (0, 90) degrees")
  if num("sim.control_dt_s") > 0 and num("sim.physics_dt_s") > 0:
    ratio = flat["sim.control_dt_s"] / flat["sim.physics_dt_s"]
    need("sim.control_dt_s", abs(ratio - round(ratio)) < 1e-6 and round(ratio) >= 1,
         "must be a whole multiple of sim.physics_dt_s")
  fr = flat["data.split_fractions"]
  need("data.split_fractions", isinstance(fr, (tuple, list)) and len(fr) == 3
       and all(isinstance(x, (int, float)) and x >= 0 for x in fr) and abs(sum(fr) - 1) < 1e-6,
       "must be 3 fractions (train, val, test) >= 0 that sum to 1")
  need("data.min_episode_frames", isinstance(flat["data.min_episode_frames"], int)
       and 1 <= flat["data.min_episode_frames"] <= num("data.steps_per_episode"),
       "must be an integer in [1, data.steps_per_episode]")
  hover_thrust = num("sim.mass_kg") * 9.81 / 4
  need("sim.max_rotor_thrust_n", num("sim.max_rotor_thrust_n") > 1.2 * hover_thrust,
       f"must exceed 1.2 x hover thrust per rotor ({1.2 * hover_thrust:.2f} N) to fly")
  need("expert.perception", flat.get("expert.perception") in ("privileged", "camera"),
       'must be "privileged" or "camera"')
  need("expert.pilot_perception", flat.get("expert.pilot_perception") in ("privileged", "camera"),
       'must be "privileged" or "camera"')
  need("expert.policy", flat.get("expert.policy") in ("pilot", "planner"),
       'must be "pilot" or "planner"')
  need("expert.memory", flat.get("expert.memory") in ("flown", "plan"), 'must be "flown" or "plan"')
  need("expert.bird_prediction", flat.get("expert.bird_prediction") in ("straight", "turning"),
       'must be "straight" or "turning"')
  for enter, leave in (("turn_enter_deg", "turn_exit_deg"), ("climb_enter_m", "climb_exit_m")):
    need(f"expert.{leave}", num(f"expert.{leave}") <= num(f"expert.{enter}"),
         f"must be <= expert.{enter} (the hysteresis band)")
  errors.extend(_check_actions(cfg.sim.actions))
  if "model" in cfg:
    from jaxnav.models import validate_model_config  # pylint: disable=import-outside-toplevel
    try:
      validate_model_config(cfg.model)
    except ValueError as e:
      errors.append(f"model: {e}")
  if errors:
    raise ConfigError("invalid config:\n  " + "\n  ".join(errors))
  return cfg


def action_names(cfg: ml_collections.ConfigDict) -> list[str]:
  return list(cfg.sim.actions.keys())


def action_table(cfg: ml_collections.ConfigDict):
  """(num_actions, 4) float array: vx, vy, vz (m/s, heading frame), yaw rate (rad/s)."""
  import numpy as np
  rows = [[a.vx_mps, a.vy_mps, a.vz_mps, math.radians(a.yaw_rate_dps)]
          for a in cfg.sim.actions.values()]
  return np.asarray(rows, np.float32)


def load_config_file(path: str | pathlib.Path) -> ml_collections.ConfigDict:
  """Loads `get_config()` from a config file path (what --config=FILE does)."""
  path = pathlib.Path(path)
  if not path.is_file():
    raise ConfigError(f"config file '{path}' does not exist")
  spec = importlib.util.spec_from_file_location(f"_jaxnav_config_{path.stem}", path)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  if not hasattr(module, "get_config"):
    raise ConfigError(f"config file '{path}' has no get_config() function")
  return module.get_config()


# Fields added after runs and datasets were first saved, each with the value that reproduces
# what was saved before it existed: a saved config without the field reads as having it, so
# old checkpoints still load and old runs and datasets resume when that value is asked for.
FIELDS_ADDED = {"expert.bird_resume_m": 0.0, "model.coord_channels": False,
                "train.change_weight": 1.0, "expert.route_cell_m": 0.0,
                "expert.route_margin_m": 0.5,   # no effect without the map
                "expert.escape_by_room": False, "expert.memory": "flown",
                "model.odometry_embed_dim": 0, "dagger.rounds": 3, "dagger.episodes": 0,
                "dagger.expert_prob": 0.0, "dagger.epochs": 2, "dagger.fly_split": "val",
                "train.data_parallel": False,   # runs before it trained on one device
                "model.victim_change": False, "expert.bird_prediction": "straight",
                "scene.birds_keep_out": False,
                "train.prefetch_batches": 4,   # how batches reach the step, not what they hold
                "train.teacher": "expert", "dagger.teacher": "same"}
SECTIONS_ADDED = ("dagger",)   # filled in whole where a saved run config predates them (a
                               # dataset's config.json, which has no `train`, never gets them)


def with_added_fields(saved: dict) -> dict:
  """A saved config (a plain dict read from JSON) with FIELDS_ADDED filled in where absent,
  in the sections it has."""
  out = {k: dict(v) if isinstance(v, dict) else v for k, v in saved.items()}
  for field, value in FIELDS_ADDED.items():
    section, key = field.split(".")
    if section in SECTIONS_ADDED and section not in out and "train" in out:
      out[section] = {}
    if isinstance(out.get(section), dict):
      out[section].setdefault(key, value)
  return out


def to_json(cfg: ml_collections.ConfigDict) -> str:
  """Canonical JSON of a config (sorted keys), used to compare a workdir with a config."""
  return json.dumps(cfg.to_dict(), sort_keys=True, indent=1, default=list)


def section_json(cfg: ml_collections.ConfigDict, sections: tuple[str, ...]) -> str:
  return json.dumps({s: cfg[s].to_dict() if isinstance(cfg[s], ml_collections.ConfigDict)
                     else cfg[s] for s in sections if s in cfg},
                    sort_keys=True, indent=1, default=list)
