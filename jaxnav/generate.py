"""Dataset regeneration. Intentionally short: flags in, `jaxnav.data.generate.generate` does the work.

  python -m jaxnav.generate --config=configs/default.py --workdir=runs/default [--export-scenes=3]
  python -m jaxnav.generate --config=configs/default.py --config.data.num_episodes=450 --workdir=runs/big
"""

import pathlib
import sys

from absl import app, flags
from ml_collections import config_flags

from jaxnav import config as jconfig
from jaxnav.data.shards import DataError

_CONFIG = config_flags.DEFINE_config_file("config", "configs/default.py", "Config file.", lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "Run directory; the dataset goes to WORKDIR/dataset.",
                               required=True)
_EXPORT = flags.DEFINE_integer("export_scenes", 0, "Also write the first N scenes as MJCF files.")
flags.register_validator("export_scenes", lambda n: n >= 0, "--export-scenes must be >= 0")


def main(argv):
  del argv
  from jaxnav.data.generate import generate  # heavy imports after flag parsing
  try:
    jconfig.validate(_CONFIG.value)
    out = pathlib.Path(_WORKDIR.value) / "dataset"
    generate(_CONFIG.value, out, export_scenes=_EXPORT.value)
  except (jconfig.ConfigError, DataError) as e:
    sys.exit(f"error: {e}")
  print(f"overview picture: {out / 'overview.png'}")


if __name__ == "__main__":
  sys.argv = [a.replace("--export-scenes", "--export_scenes") for a in sys.argv]
  app.run(main)
