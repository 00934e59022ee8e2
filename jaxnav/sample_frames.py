"""Writes one generated episode as a folder of 16-bit depth PNGs (mm) + victims.csv + labels.csv.

The folder looks like a RealSense / iPhone recording, so `python -m jaxnav.predict` reads it
the way it reads real frames:

  python -m jaxnav.sample_frames --workdir=runs/default --out=runs/sample_frames [--split=test] [--episode=N]
"""

import argparse
import pathlib
import sys

from jaxnav.data import dataset
from jaxnav.data.shards import DataError, check_free_folder
from jaxnav.infer.frames import FramesError, write_sample_folder


def main(argv=None):
  p = argparse.ArgumentParser(prog="python -m jaxnav.sample_frames", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--workdir", required=True, help="run directory holding dataset/")
  p.add_argument("--out", required=True, help="folder to create (must not exist or be empty)")
  p.add_argument("--split", default="test", choices=dataset.SPLITS)
  p.add_argument("--episode", type=int, default=None, help="episode id (default: the split's first)")
  args = p.parse_args(argv)
  try:
    out = check_free_folder(args.out, fix="pick a new --out folder")   # before any reading
  except FileExistsError as e:
    sys.exit(f"error: {e}")
  data_dir = pathlib.Path(args.workdir) / "dataset"
  try:
    episodes = dataset.manifest(data_dir)["splits"][args.split]
    if not episodes:
      raise DataError(f"split '{args.split}' of '{data_dir}' has no episodes")
    episode = episodes[0] if args.episode is None else args.episode
    write_sample_folder(data_dir, args.split, episode, out)
  except (DataError, FramesError) as e:
    sys.exit(f"error: {e}")
  print(f"wrote episode {episode} ({args.split}) to {out}")


if __name__ == "__main__":
  main()
