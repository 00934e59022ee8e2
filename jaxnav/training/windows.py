"""T-frame windows: a split kept on the device, batches as window-end indices, labels, noise, order.

A split is stored once, depth as uint16 (N, H, W); a batch is a vector of frame indices i
(the last frame of each window) and `gather` builds frames [i-T+1 .. i] where it runs
(inside the jitted step when the split lives on the device). A split too large for the
device keeps its depth in the memory-mapped shards (`dataset.MappedFrames`) and its batches
are gathered on the host, a few ahead of the step, each by its own thread
(`Split.iter_batch_args`). The order of an epoch is a pure function of (train.seed, epoch),
so a resumed run sees the same batches.
"""

from __future__ import annotations

import collections
from concurrent import futures
from typing import Any, Iterator

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.data import dataset
from jaxnav.training import parallel

ORDER_STREAM = 2      # sub-stream of np.random.default_rng([train.seed, stream, ...]) (1: label noise)


class Split:
  """One split: depth/victim/labels of every frame, window ends, on the device or the host."""

  def __init__(self, frames: dict[str, np.ndarray], seq_len: int, labels: np.ndarray | None = None,
               on_device: bool = True, put=jax.device_put, prefetch: int = 4,
               clearance: np.ndarray | None = None, weights: np.ndarray | None = None,
               birds: np.ndarray | None = None):
    """put: places each on-device array (`parallel.replicate` puts it on every device).
    prefetch: off the device, batches gathered ahead of the step (`iter_batch_args`).
    clearance: (N, D) the remembered clearance at every frame, for a model that remembers
    (`render.memory.clearance_of_frames`). weights: (N,) the loss weight of the window
    ending at each frame (`labels.bird_weights`); None: all 1. birds: (N, H) the bird head's
    targets at every frame (`labels.bird_nearness`), or None: no bird head."""
    self.seq_len = seq_len
    self.prefetch = prefetch
    self.ends = dataset.window_ends(frames["episode"], frames["step"], seq_len).astype(np.int32)
    self.labels = np.asarray(frames["label"] if labels is None else labels, np.int32)
    self.true_labels = np.asarray(frames["label"], np.int32)
    self.episode = frames["episode"]
    self.step = frames["step"]
    self.on_device = on_device
    xp = put if on_device else np.asarray
    depth = frames["depth_mm"]     # an array, or MappedFrames left in the shard files
    self.data = dict(depth_mm=put(np.asarray(depth, np.uint16)) if on_device else depth,
                     victim=xp(np.asarray(frames["victim"], np.float32)),
                     prev_action=xp(previous_actions(frames)),
                     odometry=xp(dataset.odometry(frames)),
                     label=xp(self.labels))
    if "scores" in frames:    # the expert's score of every action (soft targets)
      self.data["scores"] = xp(np.asarray(frames["scores"], np.float32))
    if "rules" in frames:     # the rules' action on every frame (train.rules_prior)
      self.data["rules"] = xp(np.asarray(frames["rules"], np.int32))
    if weights is not None:
      self.data["weight"] = xp(np.asarray(weights, np.float32))
    if clearance is not None:
      self.data["clearance"] = xp(np.asarray(clearance, np.float32))
    if birds is not None:
      self.data["bird_nearness"] = xp(np.asarray(birds, np.float32))
    self.host_depth = depth

  @property
  def num_windows(self) -> int:
    return int(self.ends.shape[0])

  def host_batch(self, idx: np.ndarray) -> dict[str, np.ndarray]:
    """The gathered batch on the host (for a split too large for the device)."""
    return gather(dict(self.data, depth_mm=self.host_depth), idx, self.seq_len)

  def batch_args(self, idx: np.ndarray, mesh=None) -> tuple:
    """What a step made with `indexed=self.on_device` takes after its first argument for
    window ends idx: (data, idx) where the split lives on the device (the step gathers),
    else (batch,) gathered here, this process's devices' rows only; idx or batch split over
    the mesh (`parallel.shard_batch`, `parallel.shard_rows`)."""
    if self.on_device:
      return self.data, parallel.shard_batch(idx, mesh)
    return (parallel.shard_rows(self.host_batch, idx, mesh),)

  def iter_batch_args(self, batches: np.ndarray, mesh=None,
                      prefetch: int | None = None) -> Iterator[tuple]:
    """`batch_args` of each row of batches (B window ends), in order.

    A split on the host is gathered and put on the device `prefetch` (default: the split's)
    batches ahead, each by its own background thread (NumPy's gathers release the GIL),
    while the device runs the steps before (0: each when asked for).
    """
    prefetch = self.prefetch if prefetch is None else prefetch
    if self.on_device or prefetch <= 0:
      for idx in batches:
        yield self.batch_args(idx, mesh)
      return
    with futures.ThreadPoolExecutor(prefetch, thread_name_prefix="jaxnav-gather") as pool:
      ahead = collections.deque()
      for idx in batches:
        ahead.append(pool.submit(self.batch_args, idx, mesh))
        if len(ahead) > prefetch:
          yield ahead.popleft().result()
      while ahead:
        yield ahead.popleft().result()


def previous_actions(frames: dict[str, np.ndarray]) -> np.ndarray:
  """(N,) int32 the action executed at the frame before each frame of its episode (-1 at an
  episode's first stored frame): what the drone flew into this frame with."""
  executed = np.asarray(frames["executed"], np.int32)
  follows = dataset.follows_previous(frames["episode"], frames["step"])
  return np.where(follows, np.roll(executed, 1), -1).astype(np.int32)


def gather(data: dict[str, Any], idx, seq_len: int) -> dict[str, Any]:
  """Window ends idx (B,) -> depth_mm (B, T, H, W) uint16 and victim (B, T, 4) of the
  window's frames [i-T+1 .. i] (and clearance (B, T, D) where the split has it), and
  prev_action (B,), odometry (B, 6) and label (B,) of frame i (and its scores (B, K), rules
  (B,), loss weight (B,) and bird head targets (B, H) where the split has them).

  NumPy in, NumPy out; JAX in (or traced), JAX out.
  """
  xp = jnp if isinstance(data["depth_mm"], jax.Array) else np    # traced: a jax.Array too
  frames = idx[:, None] + xp.arange(1 - seq_len, 1)[None, :]          # (B, T), oldest first
  return dict(**{k: data[k][frames] for k in ("depth_mm", "victim", "clearance") if k in data},
              **{k: data[k][idx] for k in ("prev_action", "odometry", "label", "scores", "rules",
                                        "weight", "bird_nearness")
                 if k in data})


def split_bytes(frames: dict[str, np.ndarray]) -> int:
  return int(frames["depth_mm"].nbytes + frames["victim"].nbytes + frames["label"].nbytes
             + frames["vel"].nbytes * 2)                                        # + odometry


# ------------------------------------------------------------------------ labels


# ------------------------------------------------------------------------ order


def steps_per_epoch(split: Split, batch_size: int, max_steps: int = 0) -> int:
  """Optimizer steps in one epoch: a pass over the windows (the last partial batch dropped),
  or at most max_steps of it (> 0: each epoch a random subset of the windows)."""
  steps = split.num_windows // batch_size
  if steps == 0:
    raise ValueError(f"{split.num_windows} training windows are fewer than train.batch_size={batch_size}; "
                     "lower the batch size or generate more episodes")
  return min(steps, max_steps) if max_steps else steps


def epoch_batches(split: Split, batch_size: int, epoch: int, seed: int,
                  balance: str = "none", max_steps: int = 0) -> np.ndarray:
  """(steps, batch_size) window-end frame indices of one epoch, a pure function of (seed, epoch).

  'none'/'weights': a permutation of all windows, the last partial batch dropped (one
  compiled shape). 'sampling': as many windows drawn with replacement, each with
  probability proportional to 1 / count of its label.
  """
  n = split.num_windows
  steps = steps_per_epoch(split, batch_size, max_steps)
  rng = np.random.default_rng([seed, ORDER_STREAM, epoch])
  if balance == "sampling":
    lab = split.labels[split.ends]
    counts = np.bincount(lab)
    p = 1.0 / counts[lab]
    pick = rng.choice(n, size=steps * batch_size, replace=True, p=p / p.sum())
  else:
    pick = rng.permutation(n)[: steps * batch_size]
  return split.ends[pick].reshape(steps, batch_size)


def eval_batches(split: Split, batch_size: int) -> tuple[np.ndarray, np.ndarray]:
  """All windows in order, padded to whole batches: (steps, B) indices and (steps, B) valid mask."""
  n = split.num_windows
  steps = max(1, -(-n // batch_size))
  idx = np.full(steps * batch_size, split.ends[0] if n else split.seq_len - 1, np.int32)
  idx[:n] = split.ends
  mask = np.zeros(steps * batch_size, bool)
  mask[:n] = True
  return idx.reshape(steps, batch_size), mask.reshape(steps, batch_size)


def histogram(labels: np.ndarray, names: list[str]) -> dict[str, int]:
  return dict(zip(names, np.bincount(labels, minlength=len(names)).tolist()))


