"""Train DroneActionNet: `python -m jaxnav.train --config=configs/default.py --workdir=DIR`.

Generates DIR/dataset first when it is missing, resumes a killed run from DIR, and accepts
`--config.train.epochs=5`-style overrides. Kept short: the work is in `jaxnav.training`.
"""

import sys

from absl import app
from absl import flags
from absl import logging
from ml_collections import config_flags

_CONFIG = config_flags.DEFINE_config_file("config", None, "Config file (configs/<name>.py).",
                                          lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "Run directory (dataset, checkpoints, metrics).")
flags.mark_flags_as_required(["config", "workdir"])


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  logging.set_verbosity(logging.WARNING)   # Orbax logs every file it writes at INFO
  from jaxnav.training import cli  # pylint: disable=import-outside-toplevel
  sys.exit(cli.run_cli(lambda: cli.train_main(_CONFIG.value, _WORKDIR.value)))


if __name__ == "__main__":
  from jaxnav.training.cli import parse_flags  # pylint: disable=g-import-not-at-top
  app.run(main, flags_parser=parse_flags)
