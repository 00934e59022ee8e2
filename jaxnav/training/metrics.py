"""Classification metrics in NumPy (Algorithm 3): accuracy, confusion matrix, per-class P/R/F1, macro-F1."""

from __future__ import annotations

import numpy as np

from jaxnav.data import dataset


def confusion_matrix(y_true, y_pred, num_classes: int) -> np.ndarray:
  """(K, K) int64 counts; row = ground truth, column = prediction."""
  y_true = np.asarray(y_true, np.int64).ravel()
  y_pred = np.asarray(y_pred, np.int64).ravel()
  if y_true.shape != y_pred.shape:
    raise ValueError(f"y_true {y_true.shape} and y_pred {y_pred.shape} differ in length")
  cm = np.zeros((num_classes, num_classes), np.int64)
  np.add.at(cm, (y_true, y_pred), 1)
  return cm


def accuracy(y_true, y_pred) -> float:
  y_true, y_pred = np.asarray(y_true).ravel(), np.asarray(y_pred).ravel()
  return float(np.mean(y_true == y_pred)) if y_true.size else float("nan")


def per_class(cm: np.ndarray) -> dict[str, np.ndarray]:
  """Precision, recall, F1 and support per class; 0 where a ratio has an empty denominator."""
  tp = np.diag(cm).astype(np.float64)
  predicted = cm.sum(0).astype(np.float64)
  support = cm.sum(1).astype(np.float64)
  precision = np.divide(tp, predicted, out=np.zeros_like(tp), where=predicted > 0)
  recall = np.divide(tp, support, out=np.zeros_like(tp), where=support > 0)
  denom = precision + recall
  f1 = np.divide(2 * precision * recall, denom, out=np.zeros_like(tp), where=denom > 0)
  return dict(precision=precision, recall=recall, f1=f1, support=cm.sum(1))


def macro_f1(cm: np.ndarray) -> float:
  """Mean F1 over the classes that occur in the ground truth or the predictions.

  This is scikit-learn's `f1_score(average='macro')` with its default labels: a class
  that is never seen nor predicted does not count, one that is seen but never
  predicted (or predicted but never seen) counts as F1 = 0.
  """
  present = (cm.sum(0) + cm.sum(1)) > 0
  if not present.any():
    return float("nan")
  return float(per_class(cm)["f1"][present].mean())


def scores(y_true, y_pred, num_classes: int) -> dict:
  """{accuracy, macro_f1} of predictions y_pred."""
  return dict(accuracy=accuracy(y_true, y_pred),
              macro_f1=macro_f1(confusion_matrix(y_true, y_pred, num_classes)))


def classification_report(y_true, y_pred, names: list[str]) -> dict:
  """Everything evaluate writes: accuracy, macro-F1, per-class P/R/F1/support, confusion."""
  cm = confusion_matrix(y_true, y_pred, len(names))
  pc = per_class(cm)
  return dict(
      num_samples=int(cm.sum()), accuracy=accuracy(y_true, y_pred), macro_f1=macro_f1(cm),
      per_class={n: dict(precision=float(pc["precision"][i]), recall=float(pc["recall"][i]),
                         f1=float(pc["f1"][i]), support=int(pc["support"][i]),
                         predicted=int(cm[:, i].sum()))
                 for i, n in enumerate(names)},
      confusion=cm.tolist(), action_names=list(names))


def onset_report(labels: np.ndarray, episode: np.ndarray, step: np.ndarray, ends: np.ndarray,
                 pred: np.ndarray, flown_last: np.ndarray | None = None) -> dict:
  """Where the errors are: at manoeuvre onsets (a frame whose label differs from the frame
  before it in its episode), in steady flight, and after an executed-action perturbation.

  labels, episode, step: (N,) per frame of the split; ends, pred: (W,) evaluated window ends
  and their predictions; flown_last: (W,) the action flown before each window's last frame.
  An expert switches where a continuous quantity crosses a threshold, so the onset frame
  looks almost like the one before it; a model that errs mostly there has learnt the
  manoeuvres and misses their exact first frame. A perturbation (the dataset's executed-
  action noise: the drone flew another action than the expert's) shows up as an action
  flown last that differs from the label before it.
  """
  labels = np.asarray(labels)
  ends, pred = np.asarray(ends), np.asarray(pred)
  before = np.maximum(ends - 1, 0)
  follows = dataset.follows_previous(np.asarray(episode), np.asarray(step))[ends]
  onset = follows & (labels[before] != labels[ends])
  wrong = pred != labels[ends]
  rate = lambda sel: float(wrong[sel].mean()) if sel.any() else 0.0
  share = lambda sel: float((wrong & sel).sum() / max(int(wrong.sum()), 1))
  out = dict(onset_fraction=float(onset.mean()) if onset.size else 0.0,
             onset_error_rate=rate(onset), steady_error_rate=rate(~onset),
             errors_at_onsets=share(onset),
             errors_repeating_previous_label=share(follows & (pred == labels[before])))
  if flown_last is not None:
    perturbed = follows & (np.asarray(flown_last) != labels[before])
    out.update(perturbed_fraction=float(perturbed.mean()) if perturbed.size else 0.0,
               perturbed_error_rate=rate(perturbed), errors_after_perturbation=share(perturbed),
               unperturbed_error_rate=rate(~perturbed))
  return out


def copy_baseline(y_true, flown_last, num_classes: int) -> dict:
  """Accuracy and macro-F1 of predicting that the drone goes on with the action it flew last.

  The model takes that action as an input, and an expert holds each manoeuvre for several
  frames, so copying it is right on every frame but the manoeuvre onsets (and the frames
  after an executed-action perturbation): what a model adds is its score above this.
  flown_last: (W,) the action flown before each window's last frame (-1 where none; those
  windows count as the most common label).
  """
  y_true, flown_last = np.asarray(y_true).ravel(), np.asarray(flown_last).ravel()
  fallback = np.bincount(y_true, minlength=num_classes).argmax() if y_true.size else 0
  return scores(y_true, np.where(flown_last >= 0, flown_last, fallback), num_classes)


def format_report(report: dict) -> str:
  """A plain-text table of a classification_report."""
  names = report["action_names"]
  w = max(8, max(len(n) for n in names))
  lines = [f"{'action':<{w}}  precision  recall     f1  support  predicted"]
  for n in names:
    r = report["per_class"][n]
    lines.append(f"{n:<{w}}  {r['precision']:9.3f}  {r['recall']:6.3f}  {r['f1']:5.3f}  "
                 f"{r['support']:7d}  {r['predicted']:9d}")
  lines.append(f"accuracy {report['accuracy']:.4f}   macro-F1 {report['macro_f1']:.4f}   "
               f"({report['num_samples']} windows)")
  if "onsets" in report:
    o = report["onsets"]
    lines.append(f"error rate at manoeuvre onsets {o['onset_error_rate']:.3f} "
                 f"({100 * o['onset_fraction']:.0f}% of windows, {100 * o['errors_at_onsets']:.0f}% of "
                 f"errors), in steady flight {o['steady_error_rate']:.3f}")
    if "perturbed_fraction" in o:
      lines.append(f"error rate after a perturbed action {o['perturbed_error_rate']:.3f} "
                   f"({100 * o['perturbed_fraction']:.0f}% of windows, "
                   f"{100 * o['errors_after_perturbation']:.0f}% of errors), elsewhere "
                   f"{o['unperturbed_error_rate']:.3f}")
  if "own_predictions" in report:
    o = report["own_predictions"]
    lines.append(f"fed its own predictions as the action flown last: accuracy {o['accuracy']:.4f}   "
                 f"macro-F1 {o['macro_f1']:.4f}")
  if "copy_baseline" in report:
    b = report["copy_baseline"]
    lines.append(f"baseline, copying the action flown last: accuracy {b['accuracy']:.4f}   "
                 f"macro-F1 {b['macro_f1']:.4f}")
  if "rules_baseline" in report:
    b = report["rules_baseline"]
    lines.append(f"baseline, the rule-based pilot (depth frame, victim vector, action flown last): "
                 f"accuracy {b['accuracy']:.4f}   macro-F1 {b['macro_f1']:.4f}")
  lines.append("")
  lines.append("confusion (rows = ground truth, columns = prediction):")
  short = [n[:6] for n in names]
  lines.append(" " * (w + 2) + " ".join(f"{s:>6}" for s in short))
  for n, row in zip(names, report["confusion"]):
    lines.append(f"{n:<{w}}  " + " ".join(f"{v:6d}" for v in row))
  return "\n".join(lines)
