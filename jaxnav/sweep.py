"""Run a sweep: `python -m jaxnav.sweep --config=configs/default.py --sweep=configs/sweeps/ablation.py [--workdir=DIR]`.

Each run trains in DIR/runs/<name> (runs with identical data sections share a dataset),
then flies the --fly split's episodes in closed loop beside the rule-based pilot and the
expert (--fly=unseen: 200 scenes in no split, the closest estimate); DIR/results.md and
DIR/results.csv hold the final and best val accuracy / macro-F1 of each and its flights'
rates of reaching a victim before any collision (`fly/*`).
"""

import pathlib
import sys

from absl import app
from absl import flags
from absl import logging
from ml_collections import config_flags

_CONFIG = config_flags.DEFINE_config_file("config", None, "Base config file (configs/<name>.py).",
                                          lock_config=True)
_SWEEP = flags.DEFINE_string("sweep", None, "Sweep file (configs/sweeps/<name>.py).")
_WORKDIR = flags.DEFINE_string("workdir", None,
                               "Sweep directory (default runs/sweeps/<sweep>-<config>).")
_FLY = flags.DEFINE_enum("fly", "val", ["val", "test", "unseen", "none"],
                         "Split whose episodes each run flies in closed loop (none: skip).")
flags.mark_flags_as_required(["config", "sweep"])


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  logging.set_verbosity(logging.WARNING)
  from jaxnav.training import cli, sweep  # pylint: disable=import-outside-toplevel
  name = f"{pathlib.Path(_SWEEP.value).stem}-{pathlib.Path(config_flags.get_config_filename(flags.FLAGS['config'])).stem}"
  workdir = _WORKDIR.value or str(pathlib.Path("runs") / "sweeps" / name)
  sys.exit(cli.run_cli(lambda: sweep.run_sweep(
      _CONFIG.value, sweep.load_sweep(_SWEEP.value), workdir, title=name,
      fly_split=None if _FLY.value == "none" else _FLY.value)))


if __name__ == "__main__":
  from jaxnav.training.cli import parse_flags  # pylint: disable=g-import-not-at-top
  app.run(main, flags_parser=parse_flags)
