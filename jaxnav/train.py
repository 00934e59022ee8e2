"""Train DroneActionNet: `python -m jaxnav.train --config=configs/default.py --workdir=DIR`.

Generates DIR/dataset first when it is missing, resumes a killed run from DIR, and accepts
`--config.train.epochs=5`-style overrides. Kept short: the work is in `jaxnav.training`.
"""

from jaxnav.training import cli

if __name__ == "__main__":
  cli.config_command(cli.train_main, "Run directory (dataset, checkpoints, metrics).")
