"""Reading a generated dataset: manifest, verified shards, splits by episode, T-frame windows."""

from __future__ import annotations

import functools
import os
import pathlib

import numpy as np

from jaxnav import distributed
from jaxnav.errors import DataError
from jaxnav.files import read_json
from jaxnav.data.shards import map_npz, read_npz

MANIFEST = "manifest.json"
SPLITS = ("train", "val", "test")
MANIFEST_KEYS = {"format", "action_names", "splits", "shards", "camera"}
MAPPED_FIELDS = ("depth_mm",)    # what `load_split(mapped=True)` leaves in the shard files


class MappedFrames:
  """One field of a split's frames left in its memory-mapped shards, read where indexed.

  Indexing with frame indices (any shape), a boolean mask or a slice reads just those frames
  (from each shard they lie in) and returns a NumPy array, as indexing the concatenated
  array would; `np.asarray` reads them all. A split of many GiB thus costs no memory
  until a batch is gathered from it.
  """

  def __init__(self, parts: list[np.ndarray]):
    self.parts = list(parts)
    self.offsets = np.cumsum([0] + [p.shape[0] for p in self.parts])
    self.shape = (int(self.offsets[-1]),) + tuple(self.parts[0].shape[1:])
    self.dtype = self.parts[0].dtype
    self.nbytes = int(sum(p.nbytes for p in self.parts))

  def __len__(self) -> int:
    return self.shape[0]

  def __getitem__(self, idx) -> np.ndarray:
    if isinstance(idx, slice):
      idx = np.arange(*idx.indices(self.shape[0]))
    idx = np.asarray(idx)
    if idx.dtype == bool:
      idx = np.flatnonzero(idx)
    flat = np.where(idx < 0, idx + self.shape[0], idx).ravel()
    if flat.size and (flat.min() < 0 or flat.max() >= self.shape[0]):
      raise IndexError(f"frame index out of range for {self.shape[0]} frames")
    if len(self.parts) == 1:
      return self.parts[0][flat].reshape(idx.shape + self.shape[1:])
    out = np.empty((flat.size,) + self.shape[1:], self.dtype)
    part = np.searchsorted(self.offsets, flat, side="right") - 1
    for p in np.unique(part):
      sel = np.flatnonzero(part == p)
      out[sel] = self.parts[p][flat[sel] - self.offsets[p]]
    return out.reshape(idx.shape + self.shape[1:])

  def __array__(self, dtype=None, copy=None):
    out = np.concatenate([np.asarray(p) for p in self.parts])
    return out if dtype is None else out.astype(dtype, copy=False)


def link_dataset(run_dir: pathlib.Path, data_dir: pathlib.Path) -> None:
  """run_dir/dataset as a relative link to a dataset that run shares (a sweep's, DAgger's);
  made by process 0 in a job of several processes, before any of them goes on."""
  distributed.first(f"the link '{run_dir / 'dataset'}'", lambda: _link_dataset(run_dir, data_dir))


def _link_dataset(run_dir: pathlib.Path, data_dir: pathlib.Path) -> None:
  link = run_dir / "dataset"
  run_dir.mkdir(parents=True, exist_ok=True)
  target = os.path.relpath(data_dir, run_dir)
  if link.is_symlink() and os.readlink(link) == target:
    return
  if link.exists() or link.is_symlink():
    raise DataError(f"'{link}' exists and is not a link to the shared dataset {data_dir}; "
                    "move it away or use a new --workdir")
  link.symlink_to(target, target_is_directory=True)


def manifest(dataset_dir: str | pathlib.Path) -> dict:
  """The manifest of a finished dataset (or DAgger recording); DataError when it is missing
  or damaged, naming the file."""
  path = pathlib.Path(dataset_dir) / MANIFEST
  if not path.is_file():
    raise DataError(f"no dataset at '{dataset_dir}' ({MANIFEST} missing); create one with "
                    f"`python -m jaxnav.generate --config=configs/default.py --workdir=DIR`")
  # The manifest only sums up verified shards, so the command that wrote it rebuilds it.
  fix = ("delete it and rerun the command that wrote it (`python -m jaxnav.generate`, or "
         "`jaxnav.dagger` for a DAgger round) with the same config and --workdir: the shards "
         "are checked against their sha256 and kept, and the manifest is written again")
  man = read_json(path, fix)
  if not isinstance(man, dict) or not MANIFEST_KEYS <= set(man):
    raise DataError(f"'{path}' is damaged (not a jaxnav manifest); {fix}")
  return man


def load_split(dataset_dir: str | pathlib.Path, split: str, mapped: bool = False) -> dict[str, np.ndarray]:
  """All frames of a split, in (episode, step) order, each shard checked against its sha256.

  mapped: the depth frames (`MAPPED_FIELDS`) stay in the memory-mapped shards as
  `MappedFrames`, read when a batch is gathered; the other fields are loaded.
  """
  if split not in SPLITS:
    raise ValueError(f"split must be one of {SPLITS}, got '{split}'")
  man = manifest(dataset_dir)
  read = map_npz if mapped else read_npz
  parts = [read(pathlib.Path(dataset_dir) / s["file"], s["sha256"])
           for s in man["shards"] if s["split"] == split]
  if not parts:
    raise DataError(f"dataset '{dataset_dir}' has no '{split}' episodes "
                    f"(data.split_fractions gives it none)")
  return {k: _join([p[k] for p in parts], mapped and k in MAPPED_FIELDS) for k in parts[0]}


def map_shard(path: str | pathlib.Path, expected_sha256: str | None = None) -> dict:
  """One shard's frames as `load_split(mapped=True)` gives a split's: `MAPPED_FIELDS` left in
  the file as `MappedFrames`, the other fields loaded."""
  return {k: _join([v], k in MAPPED_FIELDS) for k, v in map_npz(path, expected_sha256).items()}


def _join(values: list, keep_mapped: bool):
  """The frames of several shards or recordings as one field: `MappedFrames` over their
  files where keep_mapped (or where they already are), else one array in memory."""
  if keep_mapped or any(isinstance(v, MappedFrames) for v in values):
    return MappedFrames([p for v in values for p in (v.parts if isinstance(v, MappedFrames) else [v])])
  return np.concatenate([np.asarray(v) for v in values])


def concat_recordings(parts: list[dict[str, np.ndarray]], num_episodes: int) -> dict[str, np.ndarray]:
  """Frames of several recordings of the same scenes (a dataset split, DAgger rounds) as one
  split. The episode ids of part i are offset by i * num_episodes, so windows and streams
  never join frames of two recordings; every part must hold the fields of the first."""
  keys = list(parts[0])
  for i, p in enumerate(parts[1:], 1):
    missing = [k for k in keys if k not in p]
    if missing:
      raise DataError(f"recording {i} lacks the fields {missing} of the dataset it joins")
  out = {k: _join([p[k] for p in parts], False) for k in keys}
  out["episode"] = np.concatenate([np.asarray(p["episode"], np.int64) + i * num_episodes
                                   for i, p in enumerate(parts)]).astype(np.int32)
  return out


@functools.cache
def _heading_odometry():
  import jax  # pylint: disable=import-outside-toplevel
  from jaxnav import transforms  # pylint: disable=import-outside-toplevel
  return jax.jit(jax.vmap(transforms.heading_odometry))   # compiled once per frame count


def odometry(frames: dict[str, np.ndarray]) -> np.ndarray:
  """(N, 6) float32 velocity (m/s) and angular velocity (rad/s) of each stored frame in the
  heading frame (`Env.odometry` of the state it was recorded in)."""
  return np.asarray(_heading_odometry()(*(np.asarray(frames[k], np.float32)
                                          for k in ("quat", "vel", "ang_vel"))), np.float32)


def follows_previous(episode: np.ndarray, step: np.ndarray) -> np.ndarray:
  """(N,) bool: frame i is the step after frame i-1 of the same episode (False for frame 0)."""
  out = np.zeros(episode.shape[0], bool)
  out[1:] = (episode[1:] == episode[:-1]) & (step[1:] == step[:-1] + 1)
  return out


def window_ends(episode: np.ndarray, step: np.ndarray, length: int) -> np.ndarray:
  """Indices i such that frames i-length+1 .. i are consecutive steps of one episode."""
  if length < 1:
    raise ValueError(f"window length must be >= 1, got {length}")
  n = episode.shape[0]
  idx = np.arange(length - 1, n)
  start = idx - (length - 1)
  ok = (episode[start] == episode[idx]) & (step[idx] - step[start] == length - 1)
  return idx[ok]
