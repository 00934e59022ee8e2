"""Evaluation of a trained workdir on a split (Algorithms 2-3): metrics JSON, table, figures."""

from __future__ import annotations

import pathlib

import numpy as np

from jaxnav.data import dataset
from jaxnav.files import locks_workdir, writable_folder, write_json
from jaxnav.data.shards import write_npz
from jaxnav.evaluation import plots
from jaxnav.training import checkpoint, fed_back, history, metrics, splits, step, windows


@locks_workdir("workdir", create=False)     # no other command writes DIR meanwhile
def evaluate(workdir, split: str = "test", which: str = "best", num_examples: int = 4,
             progress: bool = True) -> dict:
  """Evaluates checkpoint `which` of workdir on `split` of DIR/dataset, against the labels of
  the run's train.teacher (`labels.teacher_labels`, uncorrupted).

  Writes DIR/eval/<split>.json (accuracy, macro-F1, per-class P/R/F1, confusion, the
  errors at manoeuvre onsets, the copy-the-action-flown-last baseline, the rule-based pilot's
  scores on the same windows (`jaxnav.expert.rules`), and the scores with
  the model's own previous predictions fed back: `own_predictions`, for a model that takes
  the action flown last),
  DIR/eval/<split>_predictions.npz and PNGs: accuracy_curves.png (Fig. 4), f1_curve.png
  (Fig. 5), confusion_<split>.png, examples_<split>.png (Figs. 6-8), timeline_<split>.png.

  Returns:
    The report dict written to <split>.json.
  """
  workdir = pathlib.Path(workdir)
  model, params, cfg, names = checkpoint.load_model(workdir, which)
  writable_folder(workdir / "eval")             # before any compute, not after it
  data_dir = workdir / "dataset"
  man = dataset.manifest(data_dir)
  if list(man["action_names"]) != list(names):
    raise checkpoint.CheckpointError(
        f"the dataset in {data_dir} has actions {man['action_names']}, the model {names}")
  s = splits.load_splits(cfg, data_dir, names, splits=(split,), noisy_train=False,
                       progress=progress)[split]
  predict = step.make_predict(model, cfg.train.seq_len, indexed=s.on_device,
                              rules_prior=cfg.train.rules_prior)
  logits = step.predict_split(predict, params, s, cfg.train.eval_batch_size)
  y = s.true_labels[s.ends]
  pred = np.argmax(logits, -1).astype(np.int32)
  report = metrics.classification_report(y, pred, names)
  flown_last = np.asarray(s.data["prev_action"])[s.ends]
  report["onsets"] = metrics.onset_report(s.true_labels, s.episode, s.step, s.ends, pred,
                                          flown_last)
  report["copy_baseline"] = metrics.copy_baseline(y, flown_last, len(names))
  report["rules_baseline"] = rules_scores(cfg, data_dir, split, s, y, len(names), progress)
  if model.spec.prev_action_embed_dim:   # without the input, fed back = windowed (tested)
    own = fed_back.own_logits(model, params, s, cfg.train.seq_len)
    report["own_predictions"] = metrics.scores(y, np.argmax(own, -1), len(names))
  meta = checkpoint.load_meta(workdir, which) or {}
  report.update(split=split, teacher=cfg.train.teacher, checkpoint=which,
                checkpoint_epoch=meta.get("epoch"), checkpoint_step=meta.get("step"),
                seq_len=int(cfg.train.seq_len))

  out = workdir / "eval"
  out.mkdir(parents=True, exist_ok=True)
  write_json(out / f"{split}.json", report, sort_keys=False)
  write_npz(out / f"{split}_predictions.npz", dict(
      window_end=s.ends, episode=s.episode[s.ends], step=s.step[s.ends], label=y, pred=pred,
      logits=logits.astype(np.float32)))
  figures = write_figures(workdir, out, model, s, y, pred, names, report, split,
                          num_examples)
  report["figures"] = [str(p) for p in figures]
  if progress:
    print(f"{split} split of {data_dir}, checkpoint '{which}' (epoch {meta.get('epoch')}), "
          f"labels of train.teacher = {cfg.train.teacher}:")
    print(metrics.format_report(report))
    print(f"wrote {out / (split + '.json')} and {len(figures)} figures in {out}")
  return report


def rules_scores(cfg, data_dir, split: str, s: windows.Split, y: np.ndarray, k: int,
                 progress: bool = False) -> dict:
  """Accuracy and macro-F1 of the rule-based pilot on the windows' last frames: what the
  expert's rules make of the depth frame, the victim vector and the action flown last.
  Where loading the split labelled it with the rules already (train.teacher = "rules" or
  "guarded", train.rules_prior > 0), `splits.stored_rules_labels` has them: not labelled again."""
  rules = splits.stored_rules_labels(cfg, data_dir, split,
                                     dataset.load_split(data_dir, split, mapped=True), progress)
  return metrics.scores(y, rules[s.ends], k)


def pick_examples(y: np.ndarray, pred: np.ndarray, count: int) -> np.ndarray:
  """Window positions to show: misclassified ones first (Fig. 7), then correct ones (Fig. 8)."""
  wrong, right = np.flatnonzero(y != pred), np.flatnonzero(y == pred)
  n_wrong = min(len(wrong), max(count // 2, count - len(right)))
  take = lambda ix, n: ix[np.linspace(0, len(ix) - 1, n).round().astype(int)] if n else ix[:0]
  return np.concatenate([take(wrong, n_wrong), take(right, min(len(right), count - n_wrong))])


def write_figures(workdir, out, model, s: windows.Split, y, pred, names, report, split,
                  num_examples) -> list[pathlib.Path]:
  paths = []
  epochs = history.read_metrics(pathlib.Path(workdir) / history.METRICS_FILE)
  if epochs:
    paths.append(plots.accuracy_curves(epochs, out / "accuracy_curves.png"))
    paths.append(plots.f1_curve(epochs, out / "f1_curve.png"))
  paths.append(plots.confusion(np.asarray(report["confusion"]), names, out / f"confusion_{split}.png",
                               title=f"Confusion matrix ({split}, accuracy {report['accuracy']:.3f}, "
                                     f"macro-F1 {report['macro_f1']:.3f})"))
  examples = []
  for w in pick_examples(y, pred, num_examples):
    i = int(s.ends[w])
    frames = np.asarray(s.host_depth[i - s.seq_len + 1: i + 1])
    examples.append(dict(depth=np.asarray(model.depth01(frames)), gt=names[y[w]],
                         pred=names[pred[w]], episode=int(s.episode[i]), step=int(s.step[i])))
  if examples:
    paths.append(plots.example_sequences(examples, out / f"examples_{split}.png",
                                         model.spec.depth_max_m))
  ep = s.episode[s.ends]
  first = ep == ep[0]
  paths.append(plots.label_timeline(s.step[s.ends][first], y[first], pred[first], names,
                                    out / f"timeline_{split}.png",
                                    title=f"{split} episode {int(ep[0])}: ground truth vs predicted"))
  return paths
