"""Writes one generated episode as a folder of 16-bit depth PNGs (mm) + victims.csv + labels.csv.

The folder looks like a RealSense / iPhone recording, so `python -m jaxnav.predict` reads it
the way it reads real frames:

  python -m jaxnav.sample_frames --workdir=runs/default --out=runs/sample_frames [--split=test] [--episode=N]
"""

import pathlib

from absl import flags

from jaxnav import cli

_WORKDIR = flags.DEFINE_string("workdir", None, "Run directory holding dataset/.", required=True)
_OUT = flags.DEFINE_string("out", None, "Folder to create (must not exist or be empty).",
                           required=True)
_SPLIT = flags.DEFINE_enum("split", "test", ["train", "val", "test"], "Split of the episode.")
_EPISODE = flags.DEFINE_integer("episode", None, "Episode id (default: the split's first).")


def main(argv):
  cli.no_arguments(argv)
  from jaxnav.data import dataset  # pylint: disable=import-outside-toplevel
  from jaxnav.errors import DataError  # pylint: disable=import-outside-toplevel
  from jaxnav.files import check_free_folder  # pylint: disable=import-outside-toplevel
  from jaxnav.infer.frames import write_sample_folder  # pylint: disable=import-outside-toplevel
  out = check_free_folder(_OUT.value, fix="pick a new --out folder")   # before any reading
  data_dir = pathlib.Path(_WORKDIR.value) / "dataset"
  episodes = dataset.manifest(data_dir)["splits"][_SPLIT.value]
  if not episodes:
    raise DataError(f"split '{_SPLIT.value}' of '{data_dir}' has no episodes")
  episode = episodes[0] if _EPISODE.value is None else _EPISODE.value
  write_sample_folder(data_dir, _SPLIT.value, episode, out)
  print(f"wrote episode {episode} ({_SPLIT.value}) to {out}")


if __name__ == "__main__":
  cli.run(main)
