"""Evaluation: NumPy metrics against hand-computed cases; evaluate writes its JSON and figures."""

import json

import numpy as np
import pytest

from conftest import tiny_config
from jaxnav import cli, models
from jaxnav.data import dataset
from jaxnav.evaluation import evaluate as evaluation
from jaxnav.sim.config import action_names
from jaxnav.training import checkpoint, fed_back, loop, metrics, splits
from jaxnav.training import state as tstate
from jaxnav.training import step as step_


def test_confusion_accuracy_and_per_class_by_hand():
  y = [0, 0, 0, 1, 1, 2]
  p = [0, 0, 1, 1, 2, 2]
  cm = metrics.confusion_matrix(y, p, 4)
  np.testing.assert_array_equal(cm, [[2, 1, 0, 0], [0, 1, 1, 0], [0, 0, 1, 0], [0, 0, 0, 0]])
  assert metrics.accuracy(y, p) == pytest.approx(4 / 6)
  pc = metrics.per_class(cm)
  np.testing.assert_allclose(pc["precision"], [1.0, 0.5, 0.5, 0.0])
  np.testing.assert_allclose(pc["recall"], [2 / 3, 0.5, 1.0, 0.0])
  f1 = [0.8, 0.5, 2 / 3]                       # 2PR/(P+R) per class; class 3 absent
  np.testing.assert_allclose(pc["f1"][:3], f1)
  assert metrics.macro_f1(cm) == pytest.approx(np.mean(f1))


def test_macro_f1_counts_missed_and_spurious_classes_as_zero():
  # class 1 is seen but never predicted, class 2 predicted but never seen: both F1 = 0
  cm = metrics.confusion_matrix([0, 0, 1], [0, 2, 0], 3)
  # class 0: P = 1/2, R = 1/2 -> F1 = 1/2
  assert metrics.macro_f1(cm) == pytest.approx((0.5 + 0 + 0) / 3)
  assert metrics.macro_f1(metrics.confusion_matrix([1, 1], [1, 1], 5)) == 1.0


def test_classification_report_and_table():
  r = metrics.classification_report([0, 1, 1], [0, 1, 0], ["hover", "forward"])
  assert r["num_samples"] == 3 and r["confusion"] == [[1, 0], [1, 1]]
  assert r["per_class"]["forward"] == dict(precision=1.0, recall=0.5, f1=pytest.approx(2 / 3),
                                           support=2, predicted=1)
  text = metrics.format_report(r)
  assert "forward" in text and "macro-F1" in text


def test_onset_report_splits_errors_at_manoeuvre_onsets_from_steady_flight():
  # two episodes; labels switch at frames 2 and 5 (episode 0) and never in episode 1
  labels = np.array([0, 0, 1, 1, 1, 2, 3, 3, 3])
  episode = np.array([0, 0, 0, 0, 0, 0, 1, 1, 1])
  step = np.array([0, 1, 2, 3, 4, 5, 0, 1, 2])
  ends = np.array([1, 2, 3, 4, 5, 6, 7, 8])
  pred = np.array([0, 0, 1, 1, 2, 0, 3, 3])      # wrong at frame 2 (repeats 0) and frame 6
  o = metrics.onset_report(labels, episode, step, ends, pred)
  assert o["onset_fraction"] == pytest.approx(2 / 8)           # frames 2 and 5; 6 starts episode 1
  assert o["onset_error_rate"] == pytest.approx(1 / 2)
  assert o["steady_error_rate"] == pytest.approx(1 / 6)
  assert o["errors_at_onsets"] == pytest.approx(1 / 2)
  assert o["errors_repeating_previous_label"] == pytest.approx(1 / 2)
  assert "perturbed_fraction" not in o
  # frame 1 was flown with action 2 where the expert said 0: the window ending at frame 2
  # follows a perturbation (frame 6 starts episode 1: nothing was flown before it)
  flown = np.array([0, 2, 1, 1, 1, -1, 3, 3])
  o = metrics.onset_report(labels, episode, step, ends, pred, flown)
  assert o["perturbed_fraction"] == pytest.approx(1 / 8)
  assert o["perturbed_error_rate"] == pytest.approx(1.0)        # frame 2 is one of the two errors
  assert o["errors_after_perturbation"] == pytest.approx(1 / 2)
  assert o["unperturbed_error_rate"] == pytest.approx(1 / 7)


def test_copy_baseline_repeats_the_action_flown_last():
  y = np.array([0, 0, 1, 1, 2, 2])
  flown = np.array([-1, 0, 0, 1, 1, 0])          # window 0 has none: the most common label (0)
  b = metrics.copy_baseline(y, flown, 3)
  assert b["accuracy"] == pytest.approx(3 / 6)   # right at windows 0, 1 and 3
  cm = metrics.confusion_matrix(y, [0, 0, 0, 1, 1, 0], 3)
  assert b["macro_f1"] == pytest.approx(metrics.macro_f1(cm))


def test_own_logits_stream_each_episode_like_its_windows(tiny_dataset):
  # without the action input the model's own predictions change nothing: streaming every
  # episode side by side must give the windowed logits, frame for frame
  cfg = tiny_config()
  cfg.model.prev_action_embed_dim = 0
  names = action_names(cfg.sim)
  s = splits.load_splits(cfg, tiny_dataset, names, splits=("val",), noisy_train=False)["val"]
  model = models.build_model(cfg.model)
  t, h, w = cfg.train.seq_len, cfg.camera.height, cfg.camera.width
  params = tstate.init_params(model, t, h, w, seed=0)
  windowed = step_.predict_split(step_.make_predict(model, t,
                                                      indexed=s.on_device), params, s, 16)
  own = fed_back.own_logits(model, params, s, t)
  assert own.shape == windowed.shape == (s.num_windows, len(names))
  np.testing.assert_allclose(own, windowed, atol=1e-4)
  # the 3 train episodes streamed two per call (the second call padded): the same
  tr = splits.load_splits(cfg, tiny_dataset, names, splits=("train",), noisy_train=False)["train"]
  assert len(np.unique(tr.episode)) == 3
  np.testing.assert_allclose(
      fed_back.own_logits(model, params, tr, t, episodes_per_call=2),
      fed_back.own_logits(model, params, tr, t), atol=1e-5)
  # the streams read their frames from the memory-mapped shards, one block at a time
  assert isinstance(tr.host_depth, dataset.MappedFrames)


@pytest.mark.slow
def test_evaluate_writes_json_and_figures(tiny_dataset, tmp_path, capsys):
  wd = tmp_path / "run"
  wd.mkdir()
  (wd / "dataset").symlink_to(tiny_dataset, target_is_directory=True)
  cfg = tiny_config()
  cfg.train.epochs = 2
  loop.train(cfg, wd, progress=False)
  report = evaluation.evaluate(wd, "test", num_examples=3)
  out = json.loads((wd / "eval" / "test.json").read_text())
  assert out["split"] == "test" and out["checkpoint"] == "best"
  assert set(out) >= {"accuracy", "macro_f1", "per_class", "confusion", "action_names",
                      "onsets", "copy_baseline", "own_predictions"}
  assert out["num_samples"] == report["num_samples"] > 0
  assert np.asarray(out["confusion"]).sum() == out["num_samples"]
  for name in ("accuracy_curves", "f1_curve", "confusion_test", "examples_test", "timeline_test"):
    png = wd / "eval" / f"{name}.png"
    assert png.is_file() and png.read_bytes()[:4] == b"\x89PNG", name
  pred = np.load(wd / "eval" / "test_predictions.npz")
  assert pred["pred"].shape == pred["label"].shape == (out["num_samples"],)
  printed = capsys.readouterr().out
  assert "macro-F1" in printed and "copying the action flown last" in printed
  assert "fed its own predictions" in printed
  # no checkpoint -> one clear error line through the CLI wrapper
  assert cli.run_cli(lambda: evaluation.evaluate(tmp_path / "nothing", "test")) == 1
  assert "no trained model" in capsys.readouterr().err
  with pytest.raises(checkpoint.CheckpointError):
    checkpoint.load_model(tmp_path / "nothing")
