"""DAgger: `python -m jaxnav.dagger --config=configs/default.py --workdir=DIR`.

Trains the run of the config in DIR first when it is not trained yet (as `jaxnav.train`
would), then runs `dagger.rounds` rounds. In each, the latest model flies the training
scenes on its own, the expert labels every frame from the state the model put the drone in,
and the model trains `dagger.epochs` more epochs on the dataset plus every recording so far.
Every round's model flies the `dagger.fly_split` scenes in closed loop beside the expert.

Writes DIR/dagger/round-NN/ (recording, training run, flights) and DIR/dagger/rounds.{json,
md,png}; a killed run resumes where it stopped. Overrides such as `--config.dagger.rounds=2`
work as in `jaxnav.train`.
"""

import sys

from absl import app
from absl import flags
from absl import logging
from ml_collections import config_flags

_CONFIG = config_flags.DEFINE_config_file("config", None, "Config file (configs/<name>.py).",
                                          lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "Run directory (the trained run is round 0).")
flags.mark_flags_as_required(["config", "workdir"])


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  logging.set_verbosity(logging.WARNING)
  from jaxnav.training import cli, dagger  # pylint: disable=import-outside-toplevel
  sys.exit(cli.run_cli(lambda: dagger.run(_CONFIG.value, _WORKDIR.value)))


if __name__ == "__main__":
  from jaxnav.training.cli import parse_flags  # pylint: disable=g-import-not-at-top
  app.run(main, flags_parser=parse_flags)
