"""Dataset regeneration: `python -m jaxnav.generate --config=configs/default.py --workdir=DIR`.

Writes DIR/dataset (resuming a killed run; a finished one is verified shard by shard), and
with `--export_scenes=N` the first N scenes as MJCF files MuJoCo's viewer opens. Intentionally
short: `jaxnav.data.generate.generate` does the work.

  python -m jaxnav.generate --config=configs/default.py --workdir=runs/big --config.data.num_episodes=450
"""

import pathlib

from absl import flags

from jaxnav import cli, distributed

_CONFIG = cli.define_config()
_WORKDIR = flags.DEFINE_string("workdir", None, "Run directory; the dataset goes to WORKDIR/dataset.",
                               required=True)
_EXPORT = flags.DEFINE_integer("export_scenes", 0, "Also write the first N scenes as MJCF files.",
                               lower_bound=0)


def main(argv):
  cli.no_arguments(argv)
  from jaxnav.data import config as data_config  # pylint: disable=import-outside-toplevel
  from jaxnav.data.generate import generate  # pylint: disable=import-outside-toplevel
  out = pathlib.Path(_WORKDIR.value) / "dataset"
  generate(cli.config_value(_CONFIG, data_config.SECTIONS), out, export_scenes=_EXPORT.value,
           progress=distributed.is_writer())
  print(f"overview picture: {out / 'overview.png'}")


if __name__ == "__main__":
  import sys  # pylint: disable=g-import-not-at-top
  sys.argv = [a.replace("--export-scenes", "--export_scenes") for a in sys.argv]
  cli.run(main, processes=True)
