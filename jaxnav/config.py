"""The whole jaxnav config: every stage's section, its defaults, validation and config files.

Each stage declares its own section (`jaxnav/scene/config.py`, `sim/config.py`,
`render/config.py`, `expert/config.py`, `data/config.py`, `models/config.py`,
`training/config.py`, `pipelines/config.py`); this module puts them together. Config files in
`configs/` start from `defaults()` and change a few fields.

  python -m jaxnav.config                 # every field: default, allowed values, meaning
  python -m jaxnav.config configs/gpu.py  # the fields a config file changes
"""

from __future__ import annotations

import importlib.util
import pathlib
import sys

import ml_collections

from jaxnav import schema
from jaxnav.errors import ConfigError
from jaxnav.pipelines.config import SECTIONS

__all__ = ["SECTIONS", "ConfigError", "defaults", "describe", "load_config_file", "override",
           "validate"]


def defaults() -> ml_collections.ConfigDict:
  """Every config field of jaxnav at its default. The model's depth range follows the
  camera's (`model.depth_max_m` is a reference to `camera.max_range_m`): a config that
  changes one changes both."""
  c = schema.defaults(SECTIONS)
  c.model.depth_max_m = c.camera.get_ref("max_range_m")
  return c


def validate(cfg: ml_collections.ConfigDict, reads=None) -> ml_collections.ConfigDict:
  """Raises ConfigError listing every unknown field (with the nearest name) and impossible
  value, naming the field; returns cfg unchanged if it is valid. reads: the sections a
  command reads, whose cross-field checks run (default: all)."""
  return schema.validate(cfg, SECTIONS, complete=True, checks=reads)


def override(cfg: ml_collections.ConfigDict, overrides: dict, what: str = "override"):
  """A copy of cfg with {dotted.field: value} set (as `--config.dotted.field=value` would)."""
  return schema.override(cfg, overrides, SECTIONS, what)


def describe() -> str:
  """Every field of every section as markdown tables."""
  return schema.describe(SECTIONS)


def load_config_file(path: str | pathlib.Path) -> ml_collections.ConfigDict:
  """`get_config()` of a config file (what --config=FILE loads)."""
  path = pathlib.Path(path)
  if not path.is_file():
    raise ConfigError(f"config file '{path}' does not exist; pass one of configs/*.py, e.g. "
                      "--config=configs/default.py")
  spec = importlib.util.spec_from_file_location(f"_jaxnav_config_{path.stem}", path)
  module = importlib.util.module_from_spec(spec)
  try:
    spec.loader.exec_module(module)
  except Exception as e:  # noqa: BLE001 - a user's file may raise anything
    raise ConfigError(f"config file '{path}' failed to load: {type(e).__name__}: {e}") from e
  if not hasattr(module, "get_config"):
    raise ConfigError(f"config file '{path}' has no get_config() function")
  return module.get_config()


def main(argv: list[str]) -> None:
  if len(argv) > 1:
    cfg = load_config_file(argv[1])
    changed = schema.differences(defaults(), cfg)
    print(f"{argv[1]} changes {len(changed)} field(s) from the defaults:")
    flat = {}
    for s in SECTIONS:
      for k, v in s.values(cfg).items():
        flat[s.path(k)] = v
    for k in changed:
      print(f"  {k} = {flat.get(k, cfg.get(k.split('.')[0]))!r}")
  else:
    print(describe())


if __name__ == "__main__":
  main(sys.argv)
