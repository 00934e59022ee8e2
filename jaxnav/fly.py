"""Closed-loop flights: `python -m jaxnav.fly --workdir=DIR [--split=test] [--which=best]`.

The trained model of DIR flies the held-out episodes of its split on its own: every control
step the camera is rendered, the frame goes through the model, and the action it predicts
is flown (it is also the action it is told it flew last). The expert flies the same
episodes (same scenes, birds, start and victims, from the run's config and seed), both
without executed-action noise, for `data.steps_per_episode` steps. An episode succeeds
when the drone reaches a victim and never collides; `reached_first` counts a victim
reached before any collision.

Prints a table and writes DIR/fly/<split>.json and DIR/fly/<split>.png (outcomes of both,
and the model's paths over the expert's, seen from above).
"""

import sys

from absl import app
from absl import flags
from absl import logging

_WORKDIR = flags.DEFINE_string("workdir", None, "A directory written by jaxnav.train.")
_SPLIT = flags.DEFINE_enum("split", "test", ["train", "val", "test"], "Whose episodes to fly.")
_WHICH = flags.DEFINE_enum("which", "best", ["best", "latest"], "Checkpoint: best val F1 or latest.")
_EPISODES = flags.DEFINE_integer("episodes", None, "Fly only the split's first N episodes.",
                                 lower_bound=1)
flags.mark_flags_as_required(["workdir"])


def fly(workdir, split: str = "test", which: str = "best", episodes: int | None = None,
        progress: bool = True) -> dict:
  """Flies the model of `workdir` and the expert over the split's episodes.

  Returns the report written to DIR/fly/<split>.json, plus `flights`: {'model', 'expert'}
  dicts of per-step arrays (episodes, steps) (`rollout.make_flight_fn`'s outputs).
  """
  import pathlib  # pylint: disable=import-outside-toplevel
  import time  # pylint: disable=import-outside-toplevel

  import numpy as np  # pylint: disable=import-outside-toplevel

  from jaxnav.benchmarks import device_name, expert as flights  # pylint: disable=import-outside-toplevel
  from jaxnav.benchmarks import print_table, write_results  # pylint: disable=import-outside-toplevel
  from jaxnav.data import rollout  # pylint: disable=import-outside-toplevel
  from jaxnav.data.generate import split_of_episodes  # pylint: disable=import-outside-toplevel
  from jaxnav.data.shards import DataError  # pylint: disable=import-outside-toplevel
  from jaxnav.infer import policy  # pylint: disable=import-outside-toplevel
  from jaxnav.training import checkpoint  # pylint: disable=import-outside-toplevel

  model, params, cfg, _ = checkpoint.load_model(workdir, which)
  ids = np.asarray(split_of_episodes(cfg.data.num_episodes, cfg.data.split_fractions)[split])
  if not ids.size:
    raise DataError(f"the run's config gives the '{split}' split no episodes "
                    f"(data.split_fractions={tuple(cfg.data.split_fractions)})")
  ids = ids[:episodes]
  worlds = min(cfg.data.worlds_per_batch, ids.size)
  pilot = policy.learned_policy(model, params, cfg.train.seq_len, cfg.camera.max_range_m)
  t = time.time()
  ours = flights.fly(cfg, ids, [0.0], worlds, progress, policy=pilot, desc="model flights")[0]
  seconds = time.time() - t
  theirs = flights.fly(cfg, ids, [0.0], worlds, progress, desc="expert flights")[0]
  dt = cfg.sim.control_dt_s
  rows = [flights.summary(ours, dt, pilot="model"), flights.summary(theirs, dt, pilot="expert")]
  print(f"device: {device_name()}; {ids.size} '{split}' episodes of {workdir}, checkpoint "
        f"'{which}', no action noise ({seconds:.0f} s of model flights)")
  print_table(rows)
  out = pathlib.Path(workdir) / "fly"
  out.mkdir(parents=True, exist_ok=True)
  flights.plot(out / f"{split}.png", rows, ["model", "expert"], ours,
               f"closed loop, {split} split of {workdir} ({which})", under=theirs,
               caption=" flown by the model (dotted grey: the expert's)")
  report = dict(split=split, which=which, episode_ids=ids.tolist(), model_flight_seconds=seconds)
  path = write_results(out, split, rows, report)
  print(f"wrote {path} and {out / (split + '.png')}")
  return dict(rows=rows, flights=dict(model=ours, expert=theirs), **report)


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  logging.set_verbosity(logging.WARNING)
  from jaxnav.training import cli  # pylint: disable=import-outside-toplevel
  sys.exit(cli.run_cli(lambda: fly(_WORKDIR.value, _SPLIT.value, _WHICH.value, _EPISODES.value)))


if __name__ == "__main__":
  app.run(main)
