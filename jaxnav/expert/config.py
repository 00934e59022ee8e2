"""The `expert` config section: what the drone should do, the privileged scripted experts that label every frame."""

from jaxnav.schema import POSITIVE, PROBABILITY, Bool, Choice, Field, Int, Ints, Num, Section

PRIMITIVES = ("sphere", "ellipsoid", "capsule", "box")


def _check_bands(cfg) -> list[str]:
  e, errors = cfg.expert, []
  for enter, leave in (("turn_enter_deg", "turn_exit_deg"), ("climb_enter_m", "climb_exit_m")):
    if e[leave] > e[enter]:
      errors.append(f"expert.{leave} = {e[leave]!r}: must be <= expert.{enter} (the hysteresis band)")
  cell = e.route_cell_m
  if cell != 0 and cfg.scene.area_m > 1000 * cell:
    errors.append(f"expert.route_cell_m = {cell!r}: must be 0 (no map) or a cell size (m) giving "
                  f"at most 1000 cells across scene.area_m ({cfg.scene.area_m!r})")
  return errors


EXPERT = Section("expert", "what the drone should do: the privileged experts that label every frame", (
    Field("policy", "pilot", '"pilot": one manoeuvre at a time (expert/pilot.py); "planner": '
          "sub-goal search + scored rollouts (expert/planner.py)", Choice("pilot", "planner")),
    Field("turn_enter_deg", 20.0, "pilot: yaw toward the victim beyond this bearing ...", POSITIVE),
    Field("turn_exit_deg", 4.0, "... until it is below this", POSITIVE),
    Field("climb_enter_m", 0.5, "pilot: climb or descend beyond this height error ...", POSITIVE),
    Field("climb_exit_m", 0.15, "... until it is below this", POSITIVE),
    Field("pilot_perception", "camera", "pilot: what its tube and gap tests see (\"camera\": the "
          "frustum + proximity bubble; its safety stays privileged)", Choice("privileged", "camera")),
    Field("tube_length_m", 3.0, "pilot: fly forward while this much straight ahead is open", POSITIVE),
    Field("gap_depth_m", 5.0, "pilot: a gap is a tube open this far (no dead-end pockets)", POSITIVE),
    Field("gap_search_m", 5.0, "pilot: how far to each side to look for a gap", POSITIVE),
    Field("gap_step_m", 0.25, "pilot: offset step of the gap search", POSITIVE),
    Field("backoff_m", 1.2, "pilot: back off when the scenery ahead is this close", POSITIVE),
    Field("vertical_search_m", 2.0, "pilot: how far up and down to look for a gap (under "
          "foliage, over rocks)", POSITIVE),
    Field("horizon_s", 1.5, "each scored action is held this long", POSITIVE),
    Field("directions", 16, "planner: headings fanned out to find the sub-goal", Int(1)),
    Field("lookahead_m", 8.0, "planner: how far each heading is marched", POSITIVE),
    Field("lookahead_samples", 10, "points per heading (and per tube length)", Int(1)),
    Field("free_margin_m", 0.5, "a heading or tube is blocked where clearance drops below this",
          POSITIVE),
    Field("rollout_dt_s", 0.1, "time step of the scored rollouts", POSITIVE),
    Field("response_time_s", 0.3, "first-order lag assumed for the velocity response", POSITIVE),
    Field("safe_distance_m", 1.0, "planner: clearance below this is penalised", POSITIVE),
    Field("safety_time_s", 0.6, "planner: the penalty fades as exp(-t / this)", POSITIVE),
    Field("crash_horizon_s", 0.8, "predicted contacts count as crashes up to here (~stopping "
          "time)", POSITIVE),
    Field("bird_margin_m", 0.6, "birds look this much bigger to the expert (unpredictable)", POSITIVE),
    Field("bird_prediction", "straight", 'how a bird is predicted: "straight" on at its velocity, '
          'or "turning" along its current turn (sim/birds.py `predict`)', Choice("straight", "turning")),
    Field("bird_resume_m", 1.0, "pilot: a bird wait ends once forward misses the birds by this "
          "much (0: no hysteresis)", Num(0)),
    Field("route_cell_m", 0.0, "pilot: cell (m) of a cost-to-go map of the site; 0: no map, aim "
          "at the victim", Num(0)),
    Field("route_margin_m", 0.5, "pilot: clearance the map's routes keep to the scenery", Num(0)),
    Field("escape_by_room", False, "pilot: when every action is about to hit something, keep the "
          "most room", Bool()),
    Field("progress_weight", 1.0, "planner: weight of progress to the sub-goal", Num()),
    Field("heading_weight", 3.0, "planner: weight of facing the sub-goal", Num()),
    Field("clearance_weight", 4.0, "planner: weight of the clearance penalty", Num()),
    Field("collision_penalty", 50.0, "score of an action predicted to collide", Num()),
    Field("blind_motion_weight", 0.3, "planner: cost of moving where the camera does not look", Num()),
    Field("perception", "privileged", 'planner: "privileged" (every obstacle and bird) or "camera" '
          "(the frustum and proximity_m)", Choice("privileged", "camera")),
    Field("proximity_m", 1.0, "the always-known bubble around the drone (\"camera\" perception)", Num(0)),
    Field("switch_bonus", 0.3, "planner: hysteresis bonus for keeping the action flown last", Num()),
    Field("nearest", (16, 24, 16, 16), "obstacles considered per step and type", Ints(PRIMITIVES)),
    Field("action_noise_prob", 0.1, "the dataset flies a random other action with this "
          "probability and labels the expert's", PROBABILITY),
    Field("memory", "flown", 'what the hysteresis remembers: "flown" (the action flown last, as '
          'the model sees it) or "plan" (its own last choice)', Choice("flown", "plan")),
), checks=(_check_bands,))
