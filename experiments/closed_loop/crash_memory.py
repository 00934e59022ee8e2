"""When a remembering pilot flew into something, did its memory hold it?

  python experiments/closed_loop/crash_memory.py --workdir=DIR [--workdir=DIR2 ...]

DIR: a DAgger run of a model with `model.memory_frames > 0`. Its round-1 recording holds the
model's own flights of the train scenes, frame by frame. For each episode's first collision
(the scenery or a bird) flown forward, left, backward or right, the remembered clearance in
that direction at the frame the action was chosen from (`render.memory.clearance_of_frames`
of the recording, the model's own input) says whether the memory showed what was hit: held
within `expert.backoff_m`, or only farther, or not at all (clearance = its range).

Prints one row per direction, summed over the runs, and writes crash_memory.json beside the
first run's rounds (DIR/dagger/).
"""

import argparse
import json
import pathlib

import numpy as np

from jaxnav import models
from jaxnav.data import dataset
from jaxnav.pipelines import dagger
from jaxnav.render import memory
from jaxnav.render.camera import spec_of
from jaxnav.training import checkpoint

HEADINGS = ("forward", "left", "backward", "right")   # render.memory's order, counterclockwise


def first_collisions(workdir: pathlib.Path):
  """({direction: the remembered clearance (m) that way at each first collision flown that
  way}, the run's config)."""
  round_dir = dagger.round_dir(workdir, 1)
  _, _, cfg, names = checkpoint.load_model(round_dir)
  spec = models.memory_spec(cfg.model)
  if spec is None:
    raise SystemExit(f"the model of {round_dir} remembers nothing (model.memory_frames = 0)")
  frames = dataset.load_split(round_dir / "data", "train")
  clear = memory.clearance_of_frames(spec, spec_of(cfg.camera), frames)
  out = {h: [] for h in HEADINGS}
  for e in np.unique(frames["episode"]):
    idx = np.flatnonzero(frames["episode"] == e)
    hits = idx[np.asarray(frames["collision"][idx], bool)]
    if hits.size and names[frames["executed"][hits[0]]] in HEADINGS:
      i, h = hits[0], names[frames["executed"][hits[0]]]
      out[h].append(float(clear[i, HEADINGS.index(h) * (spec.directions // 4)]))
  return out, cfg


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--workdir", action="append", required=True)
  args = parser.parse_args()
  total = {h: [] for h in HEADINGS}
  for wd in args.workdir:
    got, cfg = first_collisions(pathlib.Path(wd))
    for h in HEADINGS:
      total[h] += got[h]
  near, far = cfg.expert.backoff_m, cfg.model.memory_range_m
  rows = []
  print(f"{'flown':<10}{'collisions':>11}{f'held < {near:g} m':>14}{'held farther':>14}{'not held':>10}")
  for h in HEADINGS:
    v = np.asarray(total[h])
    row = dict(direction=h, collisions=int(v.size), held_near=int(np.sum(v < near)),
               held_farther=int(np.sum((v >= near) & (v < far))), not_held=int(np.sum(v >= far)))
    rows.append(row)
    print(f"{h:<10}{row['collisions']:>11}{row['held_near']:>14}{row['held_farther']:>14}"
          f"{row['not_held']:>10}")
  out = pathlib.Path(args.workdir[0]) / "dagger" / "crash_memory.json"
  out.write_text(json.dumps(dict(workdirs=args.workdir, backoff_m=near, range_m=far, rows=rows),
                            indent=1))
  print(f"wrote {out}")


if __name__ == "__main__":
  main()
