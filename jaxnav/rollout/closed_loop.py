"""Closed-loop flights of a trained run: its model, the rule-based pilot and the expert over the
episodes of a split.

The CLI is `python -m jaxnav.fly`; sweeps call `fly` after each run. In a job of several
processes each flies its share of the batches (`flights.fly`), every process gets the whole
report, and process 0 writes it, the picture and the video.
"""

from __future__ import annotations

import pathlib

import ml_collections
import numpy as np

from jaxnav import distributed, models
from jaxnav.data.episodes import episode_ids
from jaxnav.files import locks_workdir, writable_folder
from jaxnav.render.camera import Camera
from jaxnav.reporting import device_name, print_table, write_results
from jaxnav.rollout import flights, policies
from jaxnav.rollout import video as rollout_video
from jaxnav.sim.env import Env
from jaxnav.training import checkpoint


def sensor_config(cfg, sensor: str | None):
  """The run's `sensor` section with its model set to `sensor` (None: no sensor model)."""
  if sensor in (None, "none"):
    return None
  return ml_collections.ConfigDict(dict(cfg.sensor.to_dict(), model=sensor))


def report_name(cfg, split: str, ids: np.ndarray, weight: float, veto: bool,
                sensor: str | None) -> str:
  """The name of a flight report in DIR/fly: the split, then what was flown otherwise than the
  run's own flights (fewer episodes, another rules prior, the veto where the run flies without
  it or none where it flies with it, a sensor model), so that a flight with other settings
  never replaces one made before. The run's own: the split alone."""
  parts = [split]
  if ids.size != episode_ids(cfg, split).size:
    parts.append(f"{ids.size}ep")
  if weight != cfg.dagger.rules_prior:
    parts.append(f"w{weight:g}")
  if veto != cfg.dagger.veto:
    parts.append("veto" if veto else "noveto")
  if sensor not in (None, "none"):
    parts.append(sensor)
  return "-".join(parts)


@locks_workdir("workdir", create=False)     # no other command writes DIR meanwhile
def fly(workdir, split: str = "test", which: str = "best", episodes: int | None = None,
        progress: bool = True, reference_flights: dict | None = None,
        video: bool = False, sensor: str | None = None,
        rules_prior: float | None = None, veto: bool | None = None,
        worlds: int | None = None) -> dict:
  """Flies the model of `workdir`, the rule-based pilot (`jaxnav.expert.rules`: the
  expert's rules on the depth frame alone, and on the frames it remembers where the model
  remembers them, `model.memory_frames`, and the ring's clearance where the run's camera has
  a ring of range cameras) and the expert over the split's episodes
  (`episode_ids`).

  reference_flights: {'rules', 'expert'} from the `flights` of an earlier call on a run with
  the same data config, split and episodes (a sweep's runs sharing a dataset, DAgger's
  rounds): those flights depend on nothing else, so they are reused instead of flown again.
  Returns the report written to DIR/fly/<name>.json (`report_name`: <split> where flown as
  the run's own flights, e.g. <split>-w1-veto otherwise; rows: model, rules, expert; each
  pilot's failures by episode id, its scenery collisions by the action flown into them
  (`flights.crash_actions`), `memory`: how the model and the rules remembered, or None, and
  `ring`: the ring of range cameras both read (`camera.ring_pixels`), or None),
  plus
  `flights`: {'model', 'rules', 'expert'} dicts of per-step arrays (episodes, steps)
  (`flights.make_flight_fn`'s outputs). video: also DIR/fly/<name>.mp4, one episode flown
  by the model beside the expert (`jaxnav.rollout.video`): the first the model failed and the
  expert did not, else the first. sensor: "stereo" or "tof": the model and the rules see
  every frame, and the ring's views, as that depth sensor would report them (the run's
  `sensor` section; the expert is privileged and unaffected); None or "none": the ideal
  depth. rules_prior: > 0 also flies
  the model over the rule-based pilot (`policies.rules_prior`), as the row "model+rules";
  None: the run's `dagger.rules_prior`. veto: the model's rows (alone and over the rules)
  fly with the rules' veto on its clearance (`policies.clearance_veto` at `expert.backoff_m`:
  no level move toward scenery nearer than that, where the model has a ring or a memory);
  None: the run's `dagger.veto`. worlds: how many episodes fly at once (None: the run's
  `data.worlds_per_batch`; a GPU flies a CPU run's thousand scenes at once).
  """
  model, params, cfg, _ = checkpoint.load_model(workdir, which)
  writable_folder(pathlib.Path(workdir) / "fly")   # before any flight, not after them
  ids = episode_ids(cfg, split, episodes)
  worlds = min(worlds or cfg.data.worlds_per_batch, ids.size)
  env = Env(cfg)
  camera = Camera(env, sensor_config(cfg, sensor))
  weight = cfg.dagger.rules_prior if rules_prior is None else rules_prior
  veto = cfg.dagger.veto if veto is None else veto
  stem = report_name(cfg, split, ids, weight, veto, sensor)
  guard = policies.clearance_veto(cfg.expert.backoff_m) if veto else None
  priors = {"model": guard}         # the model alone, and over the rules where asked
  if weight > 0:
    priors["model+rules"] = policies.summed(policies.rules_prior(weight), guard)
  clock = {}                        # the model alone's flights are the timed ones
  learned = {name: flights.fly(
      env, ids, [0.0], worlds, progress, desc=f"{name} flights",
      policy=policies.learned_policy(model, params, cfg.train.seq_len, camera, prior),
      clock=clock if name == "model" else None)[0] for name, prior in priors.items()}
  ours, seconds = learned["model"], clock["seconds"]
  refs = dict(reference_flights or {})
  cache = flights.FlightCache(pathlib.Path(workdir) / "dataset" / "flights",
                              flights.cache_key(cfg, ids, camera))
  remember = models.memory_spec(model.spec)
  if "rules" not in refs:   # the rules remember what they saw as the model does, if it does
    name = "rules" if remember is None else "rules-memory-" + "-".join(f"{v:g}" for v in remember)
    refs["rules"] = cache.get(name, lambda: flights.fly(
        env, ids, [0.0], worlds, progress, policy=policies.rules_policy(camera, remember),
        desc="rule-based flights")[0])
  if "expert" not in refs:
    refs["expert"] = cache.get("expert", lambda: flights.fly(
        env, ids, [0.0], worlds, progress, desc="expert flights")[0])
  dt = cfg.sim.control_dt_s
  rows = [flights.summary(f, dt, pilot=k) for k, f in learned.items()] + [
      flights.summary(refs[k], dt, pilot=k) for k in ("rules", "expert")]
  if progress:
    print(f"device: {device_name()}; {ids.size} '{split}' episodes of {workdir}, checkpoint "
          f"'{which}', no action noise ({seconds:.0f} s of model flights, "
          f"{clock['steps_per_s']:.0f} flown steps/s)"
          + ("" if remember is None else
             f"; the model and the rules remember {remember.frames} frames")
          + ("" if camera.ring is None else
             f"; both read a ring of {camera.ring.view.width} px range cameras")
          + ("" if not veto else
             f"; the model vetoed from scenery nearer than {cfg.expert.backoff_m:g} m"))
    print_table(rows)
  out = pathlib.Path(workdir) / "fly"
  out.mkdir(parents=True, exist_ok=True)
  flights.plot(out / f"{stem}.png", rows, [r["pilot"] for r in rows], ours,
               f"closed loop, {split} split of {workdir} ({which})", under=refs["expert"],
               caption=" flown by the model (dotted grey: the expert's)")
  report = dict(split=split, name=stem, which=which,
                step=int(checkpoint.load_meta(workdir, which)["step"]),
                sensor=sensor or "none", rules_prior=float(weight),
                veto_m=float(cfg.expert.backoff_m) if veto else None,
                memory=None if remember is None else remember._asdict(),
                ring=None if camera.ring is None else dict(pixels=camera.ring.view.width,
                                                           range_m=camera.ring.range_m,
                                                           directions=camera.ring.directions),
                episode_ids=ids.tolist(), worlds=worlds, model_flight_seconds=seconds,
                model_steps_per_s=clock["steps_per_s"],
                failures={k: flights.failures(f, ids)
                          for k, f in (*learned.items(), *refs.items())},
                crash_actions={k: flights.crash_actions(f, env.action_names)
                               for k, f in (*learned.items(), *refs.items())})
  if video:
    report["video"] = str(write_video(env, camera, ids, ours, refs["expert"], out / f"{stem}.mp4"))
  path = write_results(out, stem, rows, report)
  if progress:
    print("scenery collisions by the action flown into them:")
    print_table([dict(pilot=k, **v) for k, v in report["crash_actions"].items()])
    print(f"wrote {path} and {out / (stem + '.png')}" + (f" and {report['video']}" if video else ""))
  return dict(rows=rows, flights=dict(learned, **refs), **report)


def write_video(env, camera, ids, ours: dict, expert: dict, path: pathlib.Path) -> pathlib.Path:
  """The video of one episode of these flights: the first the model failed (no victim
  reached first) and the expert did not, else the first (`jaxnav.rollout.video`). Rendered
  and written by process 0 in a job of several processes."""
  if not distributed.is_writer():
    return path
  mine, theirs = flights.outcomes(ours), flights.outcomes(expert)
  pick = np.flatnonzero(~mine["reached_first"] & theirs["reached_first"])
  e = int(pick[0]) if pick.size else 0
  what = {"scenery_collision": "hit the scenery", "bird_collision": "was hit by a bird",
          "timeout": "timed out"}
  kinds = [v for k, v in what.items() if mine[k][e]]
  outcome = ("reached a victim first" if mine["reached_first"][e] else
             kinds[0] if kinds else "reached a victim after a collision")
  return rollout_video.flight_video(
      env, camera, int(ids[e]), ours["action"][e], ours["collision"][e], expert["pos"][e],
      f"{outcome}; the expert {'reached one first' if theirs['reached_first'][e] else 'failed'}",
      path)
