"""Static structure of a disaster scene: which geom slot holds which kind of object.

Every world of a batch shares this structure (the same MJCF, the same geom types);
only placements, sizes and orientations differ, sampled in `randomize.py`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

# Primitive type ids follow mujoco.mjtGeom.
SPHERE, CAPSULE, ELLIPSOID, BOX = 2, 3, 4, 6

# object class -> (primitive type, rgba). Order is the slot order in the MJCF.
CLASSES = {
    "trunk": (CAPSULE, (0.45, 0.30, 0.18, 1.0)),
    "canopy": (ELLIPSOID, (0.20, 0.45, 0.18, 1.0)),
    "fallen": (CAPSULE, (0.38, 0.26, 0.16, 1.0)),
    "rock_box": (BOX, (0.50, 0.50, 0.48, 1.0)),
    "rock_round": (ELLIPSOID, (0.55, 0.53, 0.50, 1.0)),
    "rubble": (BOX, (0.60, 0.52, 0.42, 1.0)),
    "bush": (SPHERE, (0.25, 0.50, 0.20, 1.0)),
    "foliage": (ELLIPSOID, (0.30, 0.55, 0.22, 1.0)),
}
BIRD_RGBA = (0.15, 0.15, 0.20, 1.0)
VICTIM_RGBA = (0.95, 0.35, 0.10, 1.0)
VICTIM_RADIUS_M = 0.2
VICTIM_HALF_LENGTH_M = 0.7


@dataclasses.dataclass(frozen=True)
class SceneLayout:
  """Counts of every object class; hashable so it can be a static jit argument."""

  counts: tuple[tuple[str, int], ...]
  num_birds: int
  num_victims: int

  @classmethod
  def from_config(cls, scene_cfg) -> "SceneLayout":
    rocks_box = scene_cfg.num_rocks // 2
    counts = {
        "trunk": scene_cfg.num_trees,
        "canopy": scene_cfg.num_trees,
        "fallen": scene_cfg.num_fallen_trees,
        "rock_box": rocks_box,
        "rock_round": scene_cfg.num_rocks - rocks_box,
        "rubble": scene_cfg.num_rubble,
        "bush": scene_cfg.num_bushes,
        "foliage": scene_cfg.num_foliage,
    }
    return cls(tuple((k, counts[k]) for k in CLASSES), scene_cfg.num_birds,
               scene_cfg.victims_per_episode)

  @property
  def num_static(self) -> int:
    return sum(n for _, n in self.counts)

  @property
  def num_objects(self) -> int:
    """Obstacles in the paper's sense: static objects plus birds."""
    return self.num_static + self.num_birds

  def slices(self) -> dict[str, slice]:
    """Slot range of each class among the static obstacle geoms."""
    out, start = {}, 0
    for name, n in self.counts:
      out[name] = slice(start, start + n)
      start += n
    return out

  def slot_types(self) -> np.ndarray:
    return np.concatenate([np.full(n, CLASSES[name][0], np.int32) for name, n in self.counts]
                          + [np.zeros(0, np.int32)])

  def slot_classes(self) -> np.ndarray:
    names = list(CLASSES)
    return np.concatenate([np.full(n, names.index(name), np.int32) for name, n in self.counts]
                          + [np.zeros(0, np.int32)])
