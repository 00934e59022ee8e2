"""What a window is learned against: the teacher's labels, their statistics, and deliberate corruption.

`train.teacher` picks the labels: the stored expert's, the rule-based pilot's action on
every stored frame (a teacher that sees only what the model sees), or the rules guarded by
the expert (the rules' action unless the expert predicts that it collides). Class weights and log
priors balance the loss; `noisy_labels` corrupts a fraction on purpose (the label-noise
sweep, and `target_motion`: the seed paper's labelling).
"""

from __future__ import annotations

import numpy as np

from jaxnav.expert import rules
from jaxnav.sim.env import Env
from jaxnav.training import windows

NOISE_STREAM = 1      # sub-stream of np.random.default_rng([train.seed, stream, ...])


def target_motion_labels(victim: np.ndarray, action_table: np.ndarray) -> np.ndarray:
  """The paper's faulty labelling: the action that moves straight toward the victim.

  Looks only at the heading-frame victim vector (dx, dy, dz), ignoring obstacles: each action
  scores the cosine between its commanded velocity and the victim direction; pure yaw
  actions score half the sine of the victim's bearing toward their side; hover scores 0.
  Returns (N,) int32 action ids.
  """
  d = victim[:, :3].astype(np.float64)
  u = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
  vel = action_table[:, :3].astype(np.float64)
  speed = np.linalg.norm(vel, axis=1)
  cos = u @ (vel / np.maximum(speed, 1e-9)[:, None]).T                # (N, K)
  bearing_sin = u[:, 1] / np.maximum(np.linalg.norm(u[:, :2], axis=1), 1e-9)  # +: victim left
  yaw = np.sign(action_table[:, 3])
  score = np.where(speed[None, :] > 0, cos, 0.5 * yaw[None, :] * bearing_sin[:, None])
  return np.argmax(score, axis=1).astype(np.int32)


def noisy_labels(labels: np.ndarray, victim: np.ndarray, action_table: np.ndarray,
                 fraction: float, mode: str, seed: int) -> np.ndarray:
  """Training labels with `fraction` of frames corrupted, deterministically from seed.

  mode 'random': a uniformly random *other* action; 'target_motion': the action toward the
  victim (`target_motion_labels`), which may coincide with the expert's.
  """
  labels = np.asarray(labels, np.int32)
  if fraction <= 0:
    return labels.copy()
  rng = np.random.default_rng([seed, NOISE_STREAM])
  hit = rng.random(labels.shape[0]) < fraction
  k = action_table.shape[0]
  if mode == "random":
    other = (labels + rng.integers(1, k, size=labels.shape[0])) % k
  elif mode == "target_motion":
    other = target_motion_labels(victim, action_table)
  else:
    raise ValueError(f"unknown label noise mode {mode!r}")
  return np.where(hit, other, labels).astype(np.int32)


def bird_weights(frames: dict, weight: float, radius_m: float, chunk: int = 65536) -> np.ndarray:
  """(N,) float32 each frame's loss weight by the birds recorded with it: `weight` where a
  bird's centre lies within radius_m of the drone's, 1 elsewhere. The birds (N, B, 3) are
  read `chunk` frames at a time (mapped shards stay on disk)."""
  n = len(frames["pos"])
  near = np.zeros(n, bool)
  for i in range(0, n, chunk):
    birds = np.asarray(frames["birds"][i:i + chunk], np.float32)             # (C, B, 3)
    pos = np.asarray(frames["pos"][i:i + chunk], np.float32)                 # (C, 3)
    near[i:i + chunk] = np.min(np.linalg.norm(birds - pos[:, None], axis=-1), axis=1) < radius_m
  return np.where(near, weight, 1.0).astype(np.float32)


def bird_nearness(frames: dict, headings: int, range_m: float, chunk: int = 65536) -> np.ndarray:
  """(N, headings) float32 how near the nearest recorded bird is in each of `headings` sectors
  around the drone, counterclockwise from forward in its heading frame (yaw only), each
  360 / headings degrees wide about its heading: 1 - d / range_m for the nearest bird centre
  in the sector within range_m of the drone's (d its distance), 0 where none is. Read `chunk`
  frames at a time (mapped shards stay on disk)."""
  n = len(frames["pos"])
  out = np.zeros((n, headings), np.float32)
  for i in range(0, n, chunk):
    birds = np.asarray(frames["birds"][i:i + chunk], np.float64)             # (C, B, 3)
    pos = np.asarray(frames["pos"][i:i + chunk], np.float64)                 # (C, 3)
    w, x, y, z = np.moveaxis(np.asarray(frames["quat"][i:i + chunk], np.float64), -1, 0)
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))[:, None]  # (C, 1)
    rel = birds - pos[:, None]
    bearing = np.arctan2(rel[..., 1], rel[..., 0]) - yaw                     # (C, B)
    sector = np.round(bearing / (2 * np.pi / headings)).astype(np.int64) % headings
    near = np.clip(1.0 - np.linalg.norm(rel, axis=-1) / range_m, 0.0, 1.0)
    out[i:i + chunk] = np.max(np.where(sector[..., None] == np.arange(headings), near[..., None],
                                       0.0), axis=1)
  return out


def class_weights(labels: np.ndarray, num_classes: int) -> np.ndarray:
  """Inverse-frequency weights n / (K_present * n_c), mean 1 over samples; 0 for absent classes."""
  counts = np.bincount(labels, minlength=num_classes).astype(np.float64)
  present = counts > 0
  w = np.zeros(num_classes)
  w[present] = labels.shape[0] / (present.sum() * counts[present])
  return w.astype(np.float32)


def log_prior(labels: np.ndarray, num_classes: int) -> np.ndarray:
  """log of each class's training frequency (a class never seen counts as half a sample)."""
  counts = np.bincount(labels, minlength=num_classes).astype(np.float64)
  return np.log(np.maximum(counts, 0.5) / labels.shape[0]).astype(np.float32)


def rules_labels(cfg, frames: dict, progress: bool = False) -> np.ndarray:
  """(N,) int32 the rule-based pilot's action on every frame of a split, given the action
  flown into it (`jaxnav.expert.rules.label_frames`): the labels of train.teacher = "rules",
  a teacher that knows only what the model sees."""
  return rules.label_frames(Env(cfg), frames, windows.previous_actions(frames),
                               progress=progress)


def guarded_labels(rules_: np.ndarray, expert: np.ndarray, scores: np.ndarray,
                   collision_penalty: float) -> np.ndarray:
  """(N,) int32 the labels of train.teacher = "guarded": the rules' action `rules_` on each
  frame unless the expert's stored `scores` (N, A) predict that it collides (a score under
  -collision_penalty / 2: the penalty outweighs any other term), then the expert's `expert`.

  The rules teach what the frames and the victim vector explain; the expert corrects them
  only where its privileged safety rollout sees their action crash."""
  n = rules_.shape[0]
  crashes = scores[np.arange(n), rules_] < -0.5 * collision_penalty
  return np.where(crashes, expert, rules_).astype(np.int32)


def teacher_labels(cfg, frames: dict, by_rules: np.ndarray | None) -> np.ndarray:
  """(N,) int32 train.teacher's label of every frame of a split: "expert" the stored one,
  "rules" the rules' `by_rules` (`rules_labels` of the same frames), "guarded"
  `guarded_labels` of those and the stored expert's."""
  teacher = cfg.train.teacher
  if teacher == "expert":
    return np.asarray(frames["label"], np.int32)
  if teacher == "rules":
    return by_rules
  if teacher == "guarded":
    return guarded_labels(by_rules, np.asarray(frames["label"]), np.asarray(frames["scores"]),
                          cfg.expert.collision_penalty)
  raise ValueError(f"unknown train.teacher {teacher!r}")
