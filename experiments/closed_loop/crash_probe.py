"""Can a trained model's features tell which actions the expert sees collide? A linear probe.

  python experiments/closed_loop/crash_probe.py --workdir=runs/default/dagger/last

For windows of the run's train and val splits: the model's head features (the 64 ReLU units
before the logits, `head_fc`) and, as a baseline that needs no learning, four minima of the
last depth frame (whole frame, centre, left and right edges). The targets are the expert's
stored collision predictions, one per action (its score under -collision_penalty / 2). A
logistic regression per action is fitted on train windows and scored by its AUC on val
windows: 0.5 is chance, 1 a perfect ranking. A high AUC would make a learned safety head
worth building; a low one says the frames do not show that collision.

Prints one row per input and writes crash_probe.json to the run's eval/ folder.
"""

import argparse
import json
import pathlib

import jax
import numpy as np

from jaxnav.data import dataset
from jaxnav.training import checkpoint, splits, windows
from jaxnav.training import step as step_

BATCH = 256


def sample(split, count: int, seed: int) -> np.ndarray:
  """Window ends of `split`, `count` of them drawn without replacement."""
  rng = np.random.default_rng(seed)
  return split.ends[rng.choice(len(split.ends), size=min(count, len(split.ends)), replace=False)]


def head_features(model, params):
  """jit(batch) -> (B, 64) the model's head features (the ReLU of `head_fc`) of a batch of
  windows."""
  @jax.jit
  def head(batch):
    *inputs, clearance = step_.model_inputs(model, batch)
    _, state = model.apply({"params": params}, *inputs, clearance=clearance, method="unrolled",
                           capture_intermediates=True)
    return jax.nn.relu(state["intermediates"]["head_fc"]["__call__"][0])
  return head


def features(head, cfg, split, ends: np.ndarray):
  """(N, 64) head features (`head`, of `head_features`), (N, 4) depth minima (m) and (N, A)
  bool the expert's collision predictions of the windows that end at `ends`."""
  heads, minima, crash = [], [], []
  for i in range(0, len(ends), BATCH):
    idx = ends[i:i + BATCH]
    batch = windows.gather(split.data, idx, cfg.train.seq_len)
    heads.append(np.asarray(head(batch)))
    depth = np.asarray(batch["depth_mm"])[:, -1].astype(np.float32) / 1000.0
    depth[depth <= 0] = cfg.camera.max_range_m                      # no return: open
    h, w = depth.shape[1:]
    minima.append(np.stack([depth.min((1, 2)), depth[:, h // 4:-h // 4, w // 4:-w // 4].min((1, 2)),
                            depth[:, :, :w // 4].min((1, 2)), depth[:, :, -w // 4:].min((1, 2))], 1))
    crash.append(np.asarray(split.data["scores"][idx]) < -0.5 * cfg.expert.collision_penalty)
  return np.concatenate(heads), np.concatenate(minima), np.concatenate(crash)


def logistic_fit(x, y, steps: int = 400, lr: float = 0.5, l2: float = 1e-3):
  """Standardised inputs, one logistic regression per column of y, full-batch gradient
  descent: returns predict(x) -> (N, columns) probabilities."""
  mu, sd = x.mean(0), x.std(0) + 1e-6
  design = lambda z: np.c_[(z - mu) / sd, np.ones(len(z))]
  xs, w = design(x), np.zeros((x.shape[1] + 1, y.shape[1]))
  for _ in range(steps):
    p = 1.0 / (1.0 + np.exp(-(xs @ w)))
    w -= lr * (xs.T @ (p - y) / len(xs) + l2 * w)
  return lambda z: 1.0 / (1.0 + np.exp(-(design(z) @ w)))


def auc(p: np.ndarray, y: np.ndarray) -> float:
  """Area under the ROC curve of scores p for labels y (the Mann-Whitney statistic)."""
  ranks = np.empty(len(p))
  ranks[np.argsort(p)] = np.arange(1, len(p) + 1)
  pos, neg = y.sum(), len(y) - y.sum()
  return float((ranks[y].sum() - pos * (pos + 1) / 2) / max(pos * neg, 1))


def main():
  p = argparse.ArgumentParser()
  p.add_argument("--workdir", required=True)
  p.add_argument("--train_windows", type=int, default=12000)
  p.add_argument("--val_windows", type=int, default=4000)
  p.add_argument("--min_positives", type=int, default=20, help="fewer val collisions: no AUC")
  a = p.parse_args()
  model, params, cfg, _ = checkpoint.load_model(a.workdir, "best")
  data_dir = pathlib.Path(a.workdir) / "dataset"
  names = dataset.manifest(data_dir)["action_names"]
  loaded = splits.load_splits(cfg, data_dir, names, splits=("train", "val"), noisy_train=False)
  head = head_features(model, params)   # one program for both splits
  train = features(head, cfg, loaded["train"], sample(loaded["train"], a.train_windows, 0))
  val = features(head, cfg, loaded["val"], sample(loaded["val"], a.val_windows, 1))
  report = {"workdir": a.workdir, "val_windows": len(val[2]),
            "val_collision_share": dict(zip(names, val[2].mean(0).round(4).tolist())), "auc": {}}
  for label, cols in (("depth minima", (1,)), ("head features", (0,)), ("both", (0, 1))):
    predict = logistic_fit(np.concatenate([train[c] for c in cols], 1), train[2].astype(float))
    prob = predict(np.concatenate([val[c] for c in cols], 1))
    report["auc"][label] = {n: round(auc(prob[:, k], val[2][:, k]), 3) for k, n in enumerate(names)
                            if val[2][:, k].sum() >= a.min_positives}
    print(f"{label:14s} val AUC: " + "  ".join(f"{n} {v:.3f}" for n, v in report["auc"][label].items()))
  print("val share of windows where the expert predicts a collision: " +
        "  ".join(f"{n} {v:.3f}" for n, v in report["val_collision_share"].items()))
  out = pathlib.Path(a.workdir) / "eval" / "crash_probe.json"
  out.parent.mkdir(parents=True, exist_ok=True)
  out.write_text(json.dumps(report, indent=1))
  print(f"wrote {out}")


if __name__ == "__main__":
  main()
