"""The state of runs without their frames, to carry a job from one device call to the next.

  python experiments/closed_loop/carry_state.py pack ROOT OUT [--max_mb=40] [--part_mb=15]
  python experiments/closed_loop/carry_state.py restore STATE ROOT

A device call starts on a bare machine and hands back at most 8 plain files of 16 MiB, none
more than two folders below $OUT, so a job longer than one call (`experiments/gpu_bench.sh
gpu_dagger`) packs what it cannot remake into one tar, cut into parts of `--part_mb`, at the
end of each call, and restores it at the start of the next. `state.json` beside the parts
names each with its sha256, so a part that did not come back, or came back damaged, is
refused on restore rather than restoring half a run. What it can remake stays behind: the
frames (`*.npz`: a dataset regenerates from its config, and a DAgger round's recording is
flown again from the checkpoint named in its config.json), the videos, and all but the newest
verified step of each checkpoint (a step cut short by the end of the call is dropped, so the
run resumes from the one before; a finished DAgger round keeps its best checkpoint only,
which is all it is used for again). Links travel in the tar as links.
"""

import argparse
import hashlib
import io
import json
import os
import pathlib
import sys
import tarfile

from jaxnav.pipelines import dagger
from jaxnav.training import checkpoint

MANIFEST = "state.json"
PARTS = "state.tar"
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


def _members(root: pathlib.Path):
  """(path, relative path) of every link and wanted file under root, links not followed."""
  kept = _kept_steps(root)
  for dirpath, dirnames, filenames in os.walk(root):
    here = pathlib.Path(dirpath)
    for name in sorted(dirnames + filenames):
      src = here / name
      if src.is_symlink() or (src.is_file() and _wanted(src, kept)):
        yield src, src.relative_to(root)
    dirnames[:] = [d for d in dirnames if not (here / d).is_symlink()]


def pack(root: pathlib.Path, out: pathlib.Path, max_mb: float, part_mb: float = 15.0) -> None:
  if out.exists() and any(out.iterdir()):
    sys.exit(f"'{out}' is not empty: pack into a new folder")
  buffer, links = io.BytesIO(), 0
  with tarfile.open(fileobj=buffer, mode="w") as tar:
    for src, rel in _members(root):
      tar.add(src, arcname=str(rel), recursive=False)
      links += src.is_symlink()
  data = buffer.getvalue()
  if len(data) > max_mb * 1e6:
    sys.exit(f"the state is {len(data) / 1e6:.1f} MB, over --max_mb={max_mb:g}: it would not fit "
             "the next call's carry; fly fewer rounds or seeds")
  out.mkdir(parents=True, exist_ok=True)
  step = max(1, int(part_mb * 2**20))
  parts = {}
  for i, at in enumerate(range(0, len(data), step)):
    name = f"{PARTS}.{i:02d}"
    (out / name).write_bytes(data[at:at + step])
    parts[name] = hashlib.sha256(data[at:at + step]).hexdigest()
  (out / MANIFEST).write_text(json.dumps({"bytes": len(data), "parts": parts}, indent=1))
  print(f"packed {len(data) / 1e6:.1f} MB of '{root}' into {len(parts)} part(s) in '{out}' "
        f"({links} links)")


def restore(state: pathlib.Path, root: pathlib.Path) -> None:
  if not (state / MANIFEST).is_file():
    sys.exit(f"'{state}' holds no packed state ({MANIFEST} is missing): pass a folder that "
             "`carry_state.py pack` wrote")
  if root.exists() and any(root.iterdir()):
    sys.exit(f"'{root}' is not empty: restore into a new folder")
  manifest = json.loads((state / MANIFEST).read_text())
  chunks = []
  for name, digest in manifest["parts"].items():
    part = state / name
    chunk = part.read_bytes() if part.is_file() else None
    if chunk is None or hashlib.sha256(chunk).hexdigest() != digest:
      sys.exit(f"'{part}' is {'missing' if chunk is None else 'damaged'}: the state cannot be "
               "restored; copy every part the device handed back (its files_left_out names "
               "what it kept back), or pack with fewer seeds or rounds")
    chunks.append(chunk)
  data = b"".join(chunks)
  if len(data) != manifest["bytes"]:
    sys.exit(f"'{state}' holds {len(data)} bytes, its {MANIFEST} {manifest['bytes']}: damaged")
  root.mkdir(parents=True, exist_ok=True)
  with tarfile.open(fileobj=io.BytesIO(data), mode="r") as tar:
    tar.extractall(root, filter="data")       # nothing outside root, links included
  print(f"restored '{state}' into '{root}'")


def main():
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  sub = p.add_subparsers(dest="what", required=True)
  a = sub.add_parser("pack")
  a.add_argument("root", type=pathlib.Path)
  a.add_argument("out", type=pathlib.Path)
  a.add_argument("--max_mb", type=float, default=40.0)
  a.add_argument("--part_mb", type=float, default=15.0, help="MiB of the tar in each part")
  b = sub.add_parser("restore")
  b.add_argument("state", type=pathlib.Path)
  b.add_argument("root", type=pathlib.Path)
  args = p.parse_args()
  if args.what == "pack":
    pack(args.root, args.out, args.max_mb, args.part_mb)
  else:
    restore(args.state, args.root)


if __name__ == "__main__":
  main()
