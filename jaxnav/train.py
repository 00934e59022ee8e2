"""Train DroneActionNet: `python -m jaxnav.train --config=configs/default.py --workdir=DIR`.

Generates DIR/dataset first when it is missing, resumes a killed run from DIR, and accepts
`--config.train.epochs=5`-style overrides. Intentionally short: the work is in
`jaxnav.training.loop`. Runs as a job of several processes too (`python -m jaxnav.launch`).
"""

from absl import flags

from jaxnav import cli, distributed

_CONFIG = cli.define_config()
_WORKDIR = flags.DEFINE_string("workdir", None, "Run directory (dataset, checkpoints, metrics).",
                               required=True)


def main(argv):
  cli.no_arguments(argv)
  from jaxnav.training import loop  # pylint: disable=import-outside-toplevel
  result = loop.train(cli.config_value(_CONFIG), _WORKDIR.value,
                      progress=distributed.is_writer())
  best = result.get("best") or {}
  print(f"done: {result['epoch']} epochs, {result['step']} steps; best val/macro_f1 "
        f"{best.get('val/macro_f1', float('nan')):.4f} at epoch {best.get('epoch', '-')}; "
        f"checkpoints in {_WORKDIR.value}/checkpoints")


if __name__ == "__main__":
  cli.run(main, processes=True)
