"""Frame-wise action predictions for a folder of recorded depth frames (seed paper, Algorithm 2)."""

from __future__ import annotations

import csv
import pathlib
import warnings

import cv2
import jax
import numpy as np

from jaxnav import models
from jaxnav.errors import FramesError
from jaxnav.figures import plt, save_figure
from jaxnav.files import check_free_folder, folder_written_whole, write_json
from jaxnav.infer import frames as jframes
from jaxnav.models import streaming
from jaxnav.training import checkpoint, metrics


ANNOTATED_PX = 256       # annotated frames are upscaled (nearest) to this height for legible text


GRID_MAX = 16


def predict_frames(model, params, seq_len: int, depth01: np.ndarray, victims: np.ndarray,
                   flown: np.ndarray | None = None, odometry: np.ndarray | None = None):
  """Logits (N, K) for frames (N, H, W) in [0, 1] and victims (N, 4), one stream.

  flown (N,) int32: the action flown after each frame (a flight log), so frame i gets
  flown[i-1] as its previous action. None: unknown (-1) for every frame.
  odometry (N, 6): the drone's at each frame (a model with odometry_embed_dim > 0 needs it).
  """
  prev = np.full(depth01.shape[0], -1, np.int32)
  if flown is not None:
    prev[1:] = flown[:-1]
  logits = streaming.stream_logits(model, params, seq_len, depth01[:, None],
                                   np.asarray(victims, np.float32)[:, None], prev[:, None],
                                   None if odometry is None else np.asarray(odometry)[:, None])
  return np.asarray(logits[:, 0])


def colorize(depth01: np.ndarray) -> np.ndarray:
  """BGR uint8 image of depth in [0, 1]: near = warm, far/no return = dark."""
  img = cv2.applyColorMap(((1.0 - depth01) * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)
  scale = max(1, ANNOTATED_PX // depth01.shape[0])
  return cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)


def annotate(depth01, text_lines) -> np.ndarray:
  img = colorize(depth01)
  for k, (text, color) in enumerate(text_lines):
    y = 18 + 18 * k
    cv2.putText(img, text, (4, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, (4, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, color, 1, cv2.LINE_AA)
  return img


def check_out(out, overwrite: bool, keep=()) -> pathlib.Path:
  """Refuses an --out that holds files (unless overwrite) or that holds any of `keep` (the
  inputs: --overwrite would delete them), before any compute."""
  out = pathlib.Path(out)
  for path in keep:
    path = pathlib.Path(path).resolve()
    if path == out.resolve() or out.resolve() in path.parents:
      raise FileExistsError(f"--out '{out}' holds the input '{path}'; choose another folder")
  return check_free_folder(out, overwrite, fix="pass --overwrite or choose another folder")


def predict_folder(workdir, frames_dir, out, victims_csv=None, labels_csv=None,
                   which: str = "best", overwrite: bool = False, actions_csv=None,
                   odometry_csv=None, fovy_deg=None, intrinsics=None, depth_unit: str = "m",
                   aspect: str = "crop") -> dict:
  """Runs Algorithm 2 on a frames folder and writes its outputs; returns a summary dict.

  fovy_deg (vertical, degrees) or intrinsics (fx, fy, cx, cy pixels): the recorded camera's
  view, cropped to the model's `camera.fovy_deg`; depth_unit: of float files ("m" or "mm");
  aspect: "crop" frames of another aspect ratio to the model's, or "refuse" them
  (`jaxnav.infer.frames.read_frames`).
  """
  model, params, cfg, names = checkpoint.load_model(workdir, which)
  if models.flight_only(model.spec):
    raise FramesError(f"the model of '{workdir}' {models.flight_only(model.spec)}, which a "
                      "frames folder does not hold; fly it with `python -m jaxnav.fly` instead")
  if model.spec.odometry_embed_dim and odometry_csv is None:
    raise FramesError(
        f"the model of '{workdir}' takes the drone's odometry (model.odometry_embed_dim="
        f"{model.spec.odometry_embed_dim}): pass --odometry=CSV with one row per frame of "
        f"{', '.join(jframes.ODOMETRY_COLUMNS)}")
  if cfg.train.rules_prior:
    warnings.warn(f"the model of '{workdir}' was trained over the rule-based pilot "
                  f"(train.rules_prior = {cfg.train.rules_prior}): these are its own predictions, "
                  "not those of the policy it flies, which adds that many nats to the rules' "
                  "action (the rules need each frame's camera pose and attitude)")
  h, w, t = cfg.camera.height, cfg.camera.width, cfg.train.seq_len
  depth_mm, files = jframes.read_frames(frames_dir, h, w, cfg.camera.fovy_deg, fovy_deg,
                                        intrinsics, depth_unit, aspect)
  n = len(files)
  if victims_csv is None:
    warnings.warn("no --victims: using a zero victim vector for every frame")
    victims = np.zeros((n, 4), np.float32)
  else:
    victims = jframes.read_victims(victims_csv, n)
  labels = None if labels_csv is None else jframes.read_labels(labels_csv, n, names)
  flown = None if actions_csv is None else jframes.read_labels(actions_csv, n, names)
  odometry = None if odometry_csv is None else jframes.read_odometry(odometry_csv, n)
  out = check_out(out, overwrite, keep=[workdir, frames_dir] + [
      f for f in (victims_csv, labels_csv, actions_csv, odometry_csv) if f is not None])

  depth01 = model.depth01(depth_mm)
  logits = predict_frames(model, params, t, depth01, victims, flown, odometry)
  probs = np.asarray(jax.nn.softmax(logits, axis=-1))
  pred = probs.argmax(-1)
  padded = np.arange(n) < t - 1

  summary = dict(num_frames=n, seq_len=t, padded_frames=int(padded.sum()),
                 counts={a: int((pred == k).sum()) for k, a in enumerate(names)})
  if labels is not None:
    valid = ~padded
    summary.update(
        all_frames=metrics.classification_report(labels, pred, names),
        full_windows=metrics.classification_report(labels[valid], pred[valid], names))
    summary["accuracy"] = summary["full_windows"]["accuracy"]
    summary["macro_f1"] = summary["full_windows"]["macro_f1"]
  # a kill or an error while writing leaves --out as it was (the previous outputs too)
  with folder_written_whole(out, replace=overwrite) as tmp:
    rows = [["frame", "file", "action", "label", "padded"] + [f"p_{a}" for a in names]
            + (["true_action"] if labels is not None else [])]
    for i in range(n):
      rows.append([i, files[i].name, names[pred[i]], int(pred[i]), int(padded[i])]
                  + [f"{p:.6f}" for p in probs[i]]
                  + ([names[labels[i]]] if labels is not None else []))
    with open(tmp / "predictions.csv", "w", newline="") as f:
      csv.writer(f).writerows(rows)
    (tmp / "annotated").mkdir()
    tiles = []
    for i in range(n):
      lines = [(f"{i}: {names[pred[i]]} {probs[i, pred[i]]:.2f}" + (" (pad)" if padded[i] else ""),
                (255, 255, 255))]
      if labels is not None:
        ok = labels[i] == pred[i]
        lines.append((f"true: {names[labels[i]]}", (80, 220, 80) if ok else (80, 80, 255)))
      img = annotate(depth01[i], lines)
      jframes.write_png(tmp / "annotated" / f"{files[i].stem}.png", img)
      tiles.append(img)
    _grid(tiles, tmp / "grid.png")
    _distribution(pred, names, tmp / "distribution.png", labels)
    if labels is not None:
      write_json(tmp / "metrics.json", summary, sort_keys=False)
  return summary


def _grid(tiles, path, cols: int = 4):
  idx = np.linspace(0, len(tiles) - 1, min(GRID_MAX, len(tiles))).round().astype(int)
  sel = [tiles[i] for i in idx]
  while len(sel) % cols and len(sel) > cols:
    sel.append(np.zeros_like(sel[0]))
  rows = [np.concatenate(sel[r:r + cols], axis=1) for r in range(0, len(sel), cols)]
  jframes.write_png(path, np.concatenate(rows, axis=0))


def _distribution(pred, names, path, labels=None):
  x = np.arange(len(names))
  fig, ax = plt.subplots(figsize=(8, 3.5))
  ax.bar(x - (0.2 if labels is not None else 0), np.bincount(pred, minlength=len(names)),
         width=0.4 if labels is not None else 0.8, label="predicted")
  if labels is not None:
    ax.bar(x + 0.2, np.bincount(labels, minlength=len(names)), width=0.4, label="ground truth")
    ax.legend()
  ax.set_xticks(x, names, rotation=30, ha="right")
  ax.set_ylabel("frames")
  ax.set_title("Predicted action distribution")
  fig.tight_layout()
  save_figure(fig, path, dpi=120, tight=False)
