"""Closed-loop flights of a trained run: its model, the rule-based pilot and the expert over the
episodes of a split.

The CLI is `python -m jaxnav.fly`; sweeps call `fly` after each run.
"""

from __future__ import annotations

import pathlib
import time

from jaxnav.data.episodes import episode_ids
from jaxnav.render.camera import Camera
from jaxnav.reporting import device_name, print_table, write_results
from jaxnav.rollout import flights, policies
from jaxnav.sim.env import Env
from jaxnav.training import checkpoint


def fly(workdir, split: str = "test", which: str = "best", episodes: int | None = None,
        progress: bool = True, reference_flights: dict | None = None) -> dict:
  """Flies the model of `workdir`, the rule-based pilot (`jaxnav.expert.rules`: the
  expert's rules on the depth frame alone) and the expert over the split's episodes
  (`episode_ids`).

  reference_flights: {'rules', 'expert'} from the `flights` of an earlier call on a run with
  the same data config, split and episodes (a sweep's runs sharing a dataset, DAgger's
  rounds): those flights depend on nothing else, so they are reused instead of flown again.
  Returns the report written to DIR/fly/<split>.json (rows: model, rules, expert), plus
  `flights`: {'model', 'rules', 'expert'} dicts of per-step arrays (episodes, steps)
  (`flights.make_flight_fn`'s outputs).
  """
  model, params, cfg, _ = checkpoint.load_model(workdir, which)
  ids = episode_ids(cfg, split, episodes)
  worlds = min(cfg.data.worlds_per_batch, ids.size)
  env = Env(cfg)
  camera = Camera(env)
  pilot = policies.learned_policy(model, params, cfg.train.seq_len, camera)
  t = time.time()
  ours = flights.fly(env, ids, [0.0], worlds, progress, policy=pilot, desc="model flights")[0]
  seconds = time.time() - t
  refs = dict(reference_flights or {})
  if "rules" not in refs:
    refs["rules"] = flights.fly(env, ids, [0.0], worlds, progress, policy=policies.rules_policy(camera),
                                desc="rule-based flights")[0]
  if "expert" not in refs:
    refs["expert"] = flights.fly(env, ids, [0.0], worlds, progress, desc="expert flights")[0]
  dt = cfg.sim.control_dt_s
  rows = [flights.summary(ours, dt, pilot="model")] + [
      flights.summary(refs[k], dt, pilot=k) for k in ("rules", "expert")]
  if progress:
    print(f"device: {device_name()}; {ids.size} '{split}' episodes of {workdir}, checkpoint "
          f"'{which}', no action noise ({seconds:.0f} s of model flights)")
    print_table(rows)
  out = pathlib.Path(workdir) / "fly"
  out.mkdir(parents=True, exist_ok=True)
  flights.plot(out / f"{split}.png", rows, [r["pilot"] for r in rows], ours,
               f"closed loop, {split} split of {workdir} ({which})", under=refs["expert"],
               caption=" flown by the model (dotted grey: the expert's)")
  report = dict(split=split, which=which, step=int(checkpoint.load_meta(workdir, which)["step"]),
                episode_ids=ids.tolist(), model_flight_seconds=seconds,
                failures={k: flights.failures(f, ids) for k, f in (("model", ours), *refs.items())})
  path = write_results(out, split, rows, report)
  if progress:
    print(f"wrote {path} and {out / (split + '.png')}")
  return dict(rows=rows, flights=dict(model=ours, **refs), **report)
