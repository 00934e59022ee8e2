"""Closed-loop flights of a trained run: its model, the rule-based pilot and the expert over the
episodes of a split.

The CLI is `python -m jaxnav.fly`; sweeps call `fly` after each run.
"""

from __future__ import annotations

import pathlib
import time

import numpy as np

from jaxnav.benchmarks import device_name, print_table, write_results
from jaxnav.benchmarks import expert as flights
from jaxnav.data.generate import split_of_episodes
from jaxnav.data.shards import DataError
from jaxnav.infer import baseline, policy
from jaxnav.training import checkpoint


UNSEEN_EPISODES = 200   # scenes flown for split "unseen" unless told otherwise


def episode_ids(cfg, split: str, episodes: int | None = None) -> np.ndarray:
  """The episode ids a split flies, the first `episodes` of them. "unseen": scenes after the
  dataset's last (ids num_episodes, num_episodes + 1, ...), in no split: as many held-out
  scenes as asked for (UNSEEN_EPISODES by default), none of them ever trained or validated on."""
  if split == "unseen":
    return np.arange(cfg.data.num_episodes, cfg.data.num_episodes + (episodes or UNSEEN_EPISODES))
  ids = np.asarray(split_of_episodes(cfg.data.num_episodes, cfg.data.split_fractions)[split])
  if not ids.size:
    raise DataError(f"the run's config gives the '{split}' split no episodes "
                    f"(data.split_fractions={tuple(cfg.data.split_fractions)})")
  return ids[:episodes]


def fly(workdir, split: str = "test", which: str = "best", episodes: int | None = None,
        progress: bool = True, reference_flights: dict | None = None) -> dict:
  """Flies the model of `workdir`, the rule-based pilot (`jaxnav.infer.baseline`: the
  expert's rules on the depth frame alone) and the expert over the split's episodes
  (`episode_ids`).

  reference_flights: {'rules', 'expert'} from the `flights` of an earlier call on a run with
  the same data config, split and episodes (a sweep's runs sharing a dataset, DAgger's
  rounds): those flights depend on nothing else, so they are reused instead of flown again.
  Returns the report written to DIR/fly/<split>.json (rows: model, rules, expert), plus
  `flights`: {'model', 'rules', 'expert'} dicts of per-step arrays (episodes, steps)
  (`rollout.make_flight_fn`'s outputs).
  """
  model, params, cfg, _ = checkpoint.load_model(workdir, which)
  ids = episode_ids(cfg, split, episodes)
  worlds = min(cfg.data.worlds_per_batch, ids.size)
  pilot = policy.learned_policy(model, params, cfg.train.seq_len, cfg.camera.max_range_m)
  t = time.time()
  ours = flights.fly(cfg, ids, [0.0], worlds, progress, policy=pilot, desc="model flights")[0]
  seconds = time.time() - t
  refs = dict(reference_flights or {})
  if "rules" not in refs:
    refs["rules"] = flights.fly(cfg, ids, [0.0], worlds, progress, policy=baseline.reactive_policy(),
                                desc="rule-based flights")[0]
  if "expert" not in refs:
    refs["expert"] = flights.fly(cfg, ids, [0.0], worlds, progress, desc="expert flights")[0]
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
