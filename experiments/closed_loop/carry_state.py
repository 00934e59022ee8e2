"""The state of runs without their frames, to carry a job from one device call to the next.

  python experiments/closed_loop/carry_state.py pack ROOT OUT [--max_mb=40]
  python experiments/closed_loop/carry_state.py restore STATE ROOT

A device call starts on a bare machine and hands back only plain files under $OUT, so a job
longer than one call (`experiments/gpu_bench.sh gpu_dagger`) packs what it cannot remake at
the end of each call and restores it at the start of the next. What it can remake stays
behind: the frames (`*.npz`: a dataset regenerates from its config, and a DAgger round's
recording is flown again from the checkpoint named in its config.json), the videos, and all
but the newest verified step of each checkpoint (a step cut short by the end of the call is
dropped, so the run resumes from the one before; a finished DAgger round keeps its best
checkpoint only, which is all it is used for again). Links, which the device does not hand
back, are listed in links.json and made again on restore.
"""

import argparse
import json
import os
import pathlib
import shutil
import sys

from jaxnav.pipelines import dagger
from jaxnav.training import checkpoint

LINKS = "links.json"
LEFT_BEHIND = (".npz", ".mp4", ".lock")


def _kept_steps(root: pathlib.Path) -> dict:
  """checkpoints/<which> folder -> the name of its newest verified step (None: none is)."""
  kept = {}
  for dirpath, dirnames, filenames in os.walk(root):      # links are not followed
    if "checkpoints" in dirnames:
      for which in ("latest", "best"):
        good = checkpoint.good_steps(dirpath, which)
        if which == "latest" and dagger.TRAINED in filenames:
          good = []               # a finished round's: never resumed (dagger.train_round)
        kept[pathlib.Path(dirpath, "checkpoints", which)] = str(good[0]) if good else None
  return kept


def _wanted(path: pathlib.Path, kept: dict) -> bool:
  if path.name.endswith(LEFT_BEHIND):
    return False
  for folder, step in kept.items():
    if folder in path.parents:
      rel = path.relative_to(folder).parts
      return len(rel) == 1 or rel[0] == step     # the manager's own files, or the kept step
  return True


def pack(root: pathlib.Path, out: pathlib.Path, max_mb: float) -> None:
  if out.exists() and any(out.iterdir()):
    sys.exit(f"'{out}' is not empty: pack into a new folder")
  kept, links, size = _kept_steps(root), {}, 0
  for dirpath, dirnames, filenames in os.walk(root):
    here = pathlib.Path(dirpath)
    for name in dirnames + filenames:
      src = here / name
      rel = src.relative_to(root)
      if src.is_symlink():
        links[str(rel)] = os.readlink(src)
      elif src.is_file() and _wanted(src, kept):
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, out / rel)
        size += src.stat().st_size
    dirnames[:] = [d for d in dirnames if not (here / d).is_symlink()]
  out.mkdir(parents=True, exist_ok=True)
  (out / LINKS).write_text(json.dumps(links, indent=1, sort_keys=True))
  print(f"packed {size / 1e6:.1f} MB of '{root}' into '{out}' ({len(links)} links)")
  if size > max_mb * 1e6:
    sys.exit(f"the state is {size / 1e6:.1f} MB, over --max_mb={max_mb:g}: it would not fit the "
             "next call's carry; fly fewer rounds or seeds")


def restore(state: pathlib.Path, root: pathlib.Path) -> None:
  if not (state / LINKS).is_file():
    sys.exit(f"'{state}' holds no packed state ({LINKS} is missing): pass a folder that "
             "`carry_state.py pack` wrote")
  if root.exists() and any(root.iterdir()):
    sys.exit(f"'{root}' is not empty: restore into a new folder")
  shutil.copytree(state, root, ignore=shutil.ignore_patterns(LINKS), dirs_exist_ok=True)
  for rel, target in json.loads((state / LINKS).read_text()).items():
    (root / rel).parent.mkdir(parents=True, exist_ok=True)
    os.symlink(target, root / rel)
  print(f"restored '{state}' into '{root}'")


def main():
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  sub = p.add_subparsers(dest="what", required=True)
  a = sub.add_parser("pack")
  a.add_argument("root", type=pathlib.Path)
  a.add_argument("out", type=pathlib.Path)
  a.add_argument("--max_mb", type=float, default=40.0)
  b = sub.add_parser("restore")
  b.add_argument("state", type=pathlib.Path)
  b.add_argument("root", type=pathlib.Path)
  args = p.parse_args()
  if args.what == "pack":
    pack(args.root, args.out, args.max_mb)
  else:
    restore(args.state, args.root)


if __name__ == "__main__":
  main()
