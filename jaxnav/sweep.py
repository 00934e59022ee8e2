"""Run a sweep: `python -m jaxnav.sweep --config=configs/default.py --sweep=configs/sweeps/ablation.py [--workdir=DIR]`.

Each run trains in DIR/runs/<name> (runs with identical data sections share a dataset),
then flies the --fly split's episodes in closed loop beside the rule-based pilot and the
expert (--fly=unseen: 200 scenes in no split); DIR/results.md and DIR/results.csv hold the
final and best val accuracy / macro-F1 of each and its flights' rates of reaching a victim
before any collision (`fly/*`).
"""

import pathlib

from absl import flags
from ml_collections import config_flags

from jaxnav import cli

_CONFIG = cli.define_config()
_SWEEP = flags.DEFINE_string("sweep", None, "Sweep file (configs/sweeps/<name>.py).", required=True)
_WORKDIR = flags.DEFINE_string("workdir", None,
                               "Sweep directory (default runs/sweeps/<sweep>-<config>).")
_FLY = flags.DEFINE_enum("fly", "val", ["val", "test", "tune", "unseen", "none"],
                         "Split whose episodes each run flies in closed loop (none: skip).")


def main(argv):
  cli.no_arguments(argv)
  from jaxnav.pipelines import sweep  # pylint: disable=import-outside-toplevel
  config_file = config_flags.get_config_filename(flags.FLAGS["config"])
  name = f"{pathlib.Path(_SWEEP.value).stem}-{pathlib.Path(config_file).stem}"
  workdir = _WORKDIR.value or str(pathlib.Path("runs") / "sweeps" / name)
  sweep.run_sweep(cli.config_value(_CONFIG), sweep.load_sweep(_SWEEP.value), workdir, title=name,
                  fly_split=None if _FLY.value == "none" else _FLY.value)


if __name__ == "__main__":
  cli.run(main)
