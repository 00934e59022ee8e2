"""PNG figures of a run: accuracy and F1 curves (Figs. 4-5), confusion matrix, example sequences (Figs. 6-8)."""

from __future__ import annotations

import pathlib

import numpy as np

from jaxnav.figures import plt, save_figure


def accuracy_curves(history: list[dict], path) -> pathlib.Path:
  """Train and val accuracy over epochs (the paper's Fig. 4)."""
  ep = [m["epoch"] for m in history]
  fig, ax = plt.subplots(figsize=(6, 3.6))
  ax.plot(ep, [m["train/accuracy"] for m in history], "o-", ms=3, label="train")
  ax.plot(ep, [m["val/accuracy"] for m in history], "s-", ms=3, label="validation")
  ax.set(xlabel="epoch", ylabel="accuracy", ylim=(0, 1.02), title="Training and validation accuracy")
  ax.grid(alpha=0.3)
  ax.legend()
  return save_figure(fig, path)


def f1_curve(history: list[dict], path) -> pathlib.Path:
  """Validation macro-F1 over epochs (the paper's Fig. 5)."""
  ep = [m["epoch"] for m in history]
  fig, ax = plt.subplots(figsize=(6, 3.6))
  ax.plot(ep, [m["val/macro_f1"] for m in history], "o-", ms=3, color="tab:green")
  ax.set(xlabel="epoch", ylabel="macro-F1", ylim=(0, 1.02), title="Validation macro-F1")
  ax.grid(alpha=0.3)
  return save_figure(fig, path)


def confusion(cm: np.ndarray, names: list[str], path, title: str = "Confusion matrix") -> pathlib.Path:
  """Row-normalised colours, raw counts as text; rows = ground truth."""
  cm = np.asarray(cm)
  rows = cm.sum(1, keepdims=True)
  norm = np.divide(cm, rows, out=np.zeros(cm.shape), where=rows > 0)
  k = len(names)
  fig, ax = plt.subplots(figsize=(1.0 + 0.6 * k, 0.8 + 0.55 * k))
  im = ax.imshow(norm, cmap="Blues", vmin=0, vmax=1)
  for i in range(k):
    for j in range(k):
      if cm[i, j]:
        ax.text(j, i, str(cm[i, j]), ha="center", va="center", fontsize=7,
                color="white" if norm[i, j] > 0.5 else "black")
  ax.set_xticks(range(k), names, rotation=45, ha="right", fontsize=8)
  ax.set_yticks(range(k), names, fontsize=8)
  ax.set(xlabel="predicted", ylabel="ground truth", title=title)
  fig.colorbar(im, ax=ax, fraction=0.046, label="fraction of row")
  return save_figure(fig, path)


def example_sequences(examples: list[dict], path, max_range_m: float) -> pathlib.Path:
  """One row per example: its T depth frames, the last titled with GT vs prediction (Figs. 6-8).

  Each example: depth (T, H, W) float in [0, 1], gt, pred (names), episode, step (of the last frame).
  """
  t = max(e["depth"].shape[0] for e in examples)
  fig, axes = plt.subplots(len(examples), t, figsize=(1.4 * t + 0.4, 1.6 * len(examples) + 0.2),
                           squeeze=False)
  for r, e in enumerate(examples):
    n = e["depth"].shape[0]
    for c in range(t):
      ax = axes[r, c]
      ax.set_xticks([])
      ax.set_yticks([])
      if c >= n:
        ax.axis("off")
        continue
      ax.imshow(e["depth"][c], cmap="magma_r", vmin=0, vmax=1)
      ax.set_title(f"F{e['step'] - n + 1 + c}", fontsize=7)
    ok = e["gt"] == e["pred"]
    last = axes[r, n - 1]
    last.set_title(f"GT: {e['gt']}\npred: {e['pred']}", fontsize=7,
                   color="tab:green" if ok else "tab:red")
    for side in last.spines.values():
      side.set_color("tab:green" if ok else "tab:red")
      side.set_linewidth(2)
    axes[r, 0].set_ylabel(f"ep {e['episode']}", fontsize=7)
  fig.suptitle(f"Depth windows (bright = near, black = beyond {max_range_m:g} m); GT vs predicted action of the last frame",
               fontsize=8)
  return save_figure(fig, path)


def label_timeline(steps: np.ndarray, gt: np.ndarray, pred: np.ndarray, names: list[str], path,
                   title: str) -> pathlib.Path:
  """Ground-truth vs predicted action id over the frames of one episode."""
  fig, ax = plt.subplots(figsize=(8, 3))
  ax.step(steps, gt, where="mid", lw=2, label="ground truth")
  ax.plot(steps, pred, "x", ms=4, color="tab:red", label="predicted")
  ax.set_yticks(range(len(names)), names, fontsize=7)
  ax.set(xlabel="frame (control step)", title=title)
  ax.grid(alpha=0.3)
  ax.legend(fontsize=7, loc="upper right")
  return save_figure(fig, path)


def plot_rounds(path, rows: list[dict], title: str, split: str = "val") -> pathlib.Path:
  """DAgger rounds: closed-loop victims reached before any collision over the `split` scenes
  (the expert's and the rule-based pilot's as lines) and the val macro-F1 of each round's best checkpoint."""
  r = [row["round"] for row in rows]
  fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
  flown = [row for row in rows if row.get("fly_reached_first") is not None]
  if flown:                                # rounds flown (with dagger.fly_rounds="last", not all)
    a.bar([row["round"] for row in flown], [row["fly_reached_first"] for row in flown],
          color="tab:blue", label="model")
    a.axhline(rows[0]["expert_reached_first"], color="k", ls="--", label="expert")
    if rows[0].get("rules_reached_first") is not None:
      a.axhline(rows[0]["rules_reached_first"], color="tab:red", ls=":",
                label="rule-based (depth only)")
    a.legend(loc="upper left", fontsize=8)
  a.set(xlabel="DAgger round (0: trained on the dataset only)", ylabel="victim reached first",
        ylim=(0, 1.12), xticks=r, title=f"Closed loop, {split} scenes")
  b.plot(r, [row["val_macro_f1"] for row in rows], "o-", color="tab:green", label="macro-F1")
  b.plot(r, [row["val_accuracy"] for row in rows], "s-", color="tab:orange", label="accuracy")
  b.set(xlabel="DAgger round", ylim=(0, 1.02), xticks=r, title="Validation windows (best epoch)")
  b.legend(loc="lower right")
  for ax in (a, b):
    ax.grid(alpha=0.3)
  fig.suptitle(title, fontsize=9)
  return save_figure(fig, path)
