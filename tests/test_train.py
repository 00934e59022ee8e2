"""Training: windows, labels, the jitted step, checkpoints, resume, NaN handling, CLI overrides."""

import json
import os
import pathlib
import shutil
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from conftest import tiny_config
from jaxnav import config as jconfig
from jaxnav import models
from jaxnav.data import dataset
from jaxnav.errors import CheckpointError, ConfigError, TrainingDiverged
from jaxnav.render import memory
from jaxnav.render.camera import spec_of
from jaxnav.sim.config import action_names, action_table
from jaxnav.training import augment, checkpoint, history, labels, losses, loop, splits, windows
from jaxnav.training import state as tstate
from jaxnav.training import step as step_
from jaxnav.training.config import validate as validate_all

REPO = pathlib.Path(__file__).resolve().parents[1]


def workdir_with(tmp: pathlib.Path, data_dir: pathlib.Path) -> pathlib.Path:
  """A fresh workdir whose dataset is the session's tiny dataset (no regeneration)."""
  tmp.mkdir(parents=True, exist_ok=True)
  (tmp / "dataset").symlink_to(data_dir, target_is_directory=True)
  return tmp


def tiny(**train):
  cfg = tiny_config()
  cfg.train.update(train)
  return cfg


# ------------------------------------------------------------------ config


@pytest.mark.parametrize("field,value", [("seq_len", 0), ("batch_size", 2.5), ("learning_rate", -1.0),
                                         ("class_balance", "oversample"), ("label_noise", 1.5),
                                         ("label_noise_mode", "flip"), ("lr_schedule", "linear"),
                                         ("mirror_prob", 2.0), ("logit_adjust_tau", -1.0),
                                         ("change_weight", 0.0), ("prefetch_batches", -1),
                                         ("teacher", "planner"), ("average_decay", 1.0)])
def test_validate_train_config_names_the_field(field, value):
  cfg = tiny_config()
  with cfg.ignore_type():
    cfg.train[field] = value
  with pytest.raises(jconfig.ConfigError, match=f"train.{field}"):
    validate_all(cfg)


def test_victim_change_needs_two_frames():
  cfg = tiny_config()
  cfg.model.victim_change, cfg.train.seq_len = True, 1
  with pytest.raises(jconfig.ConfigError, match="model.victim_change = True needs train.seq_len >= 2"):
    validate_all(cfg)
  cfg.train.seq_len = 2
  validate_all(cfg)
  cfg.model.victim_change, cfg.model.clearance_change = False, True   # and the clearance's
  cfg.camera.ring_pixels, cfg.model.memory_frames = 0, 0
  with pytest.raises(jconfig.ConfigError, match="clearance_change = True reads the change of a "
                     "clearance the model has none of"):
    validate_all(cfg)
  cfg.camera.ring_pixels, cfg.train.seq_len = 8, 1
  with pytest.raises(jconfig.ConfigError, match="clearance_change = True needs train.seq_len >= 2"):
    validate_all(cfg)
  cfg.train.seq_len = 2
  validate_all(cfg)
  cfg.model.ego_motion = True                      # the drone's own motion taken out
  validate_all(cfg)
  cfg.camera.ring_range_m = 4.0
  with pytest.raises(jconfig.ConfigError, match=r"ego_motion .* camera.ring_range_m = 4.0; set "
                     "them equal"):
    validate_all(cfg)
  cfg.camera.ring_range_m, cfg.model.clearance_change = cfg.model.memory_range_m, False
  with pytest.raises(jconfig.ConfigError, match="ego_motion = True .* set model.clearance_change"):
    validate_all(cfg)


def test_weighted_cross_entropy_combines_class_and_sample_weights():
  logits = jnp.array([[2.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
  labels = jnp.array([0, 0, 1])
  ce = np.log(np.exp(np.asarray(logits)).sum(1)) - np.asarray(logits)[np.arange(3), labels]
  plain = losses.weighted_cross_entropy(logits, labels, None)
  np.testing.assert_allclose(plain, ce.mean(), rtol=1e-6)
  cw, sw = jnp.array([1.0, 3.0]), jnp.array([1.0, 2.0, 0.5])
  w = np.array([1.0, 1.0, 3.0]) * np.asarray(sw)
  np.testing.assert_allclose(losses.weighted_cross_entropy(logits, labels, cw, sw),
                             (w * ce).sum() / w.sum(), rtol=1e-6)
  np.testing.assert_allclose(losses.weighted_cross_entropy(logits, labels, None, sw),
                             (np.asarray(sw) * ce).sum() / np.asarray(sw).sum(), rtol=1e-6)


# ------------------------------------------------------------------ windows and labels


def fake_frames(lengths=(5, 3, 6), hw=4):
  ep = np.concatenate([np.full(n, e) for e, n in enumerate(lengths)]).astype(np.int32)
  step = np.concatenate([np.arange(n) for n in lengths]).astype(np.int32)
  n = ep.shape[0]
  depth = (np.arange(n, dtype=np.uint16)[:, None, None] * np.ones((1, hw, hw), np.uint16))
  return dict(depth_mm=depth, victim=np.arange(4 * n, dtype=np.float32).reshape(n, 4),
              label=(np.arange(n) % 3).astype(np.int32), executed=(np.arange(n) % 5).astype(np.int32),
              episode=ep, step=step, quat=np.tile(np.float32([1, 0, 0, 0]), (n, 1)),
              vel=np.arange(3 * n, dtype=np.float32).reshape(n, 3),
              ang_vel=-np.arange(3 * n, dtype=np.float32).reshape(n, 3))


def test_gather_builds_consecutive_windows_of_one_episode():
  frames = fake_frames()
  s = windows.Split(frames, seq_len=3, on_device=False)
  # episode 0: frames 0-4 -> ends 2,3,4; episode 1: 5-7 -> end 7; episode 2: 8-13 -> ends 10..13
  np.testing.assert_array_equal(s.ends, [2, 3, 4, 7, 10, 11, 12, 13])
  b = windows.gather(s.data, s.ends, 3)
  assert b["depth_mm"].shape == (8, 3, 4, 4) and b["depth_mm"].dtype == np.uint16
  np.testing.assert_array_equal(b["depth_mm"][:, :, 0, 0], s.ends[:, None] + np.arange(-2, 1))
  np.testing.assert_array_equal(b["label"], frames["label"][s.ends])
  np.testing.assert_array_equal(b["victim"], frames["victim"][s.ends[:, None] + np.arange(-2, 1)])
  # level and heading along x: the odometry is the stored velocity and angular velocity
  np.testing.assert_allclose(b["odometry"], np.concatenate([frames["vel"], frames["ang_vel"]], 1)[s.ends])
  # the action flown into the window's last frame: the previous frame's executed action
  np.testing.assert_array_equal(b["prev_action"], frames["executed"][s.ends - 1])
  np.testing.assert_array_equal(windows.previous_actions(frames)[[0, 5, 8]], [-1, -1, -1])
  dev = windows.Split(frames, seq_len=3, on_device=True)
  bj = jax.jit(lambda d, i: windows.gather(d, i, 3))(dev.data, jnp.asarray(s.ends))
  for k in b:
    np.testing.assert_array_equal(np.asarray(bj[k]), b[k])


def test_batches_gathered_ahead_by_threads_come_in_order(tmp_path):
  from jaxnav.data.shards import write_npz  # pylint: disable=import-outside-toplevel
  frames = fake_frames((40, 30, 50))
  write_npz(tmp_path / "s.npz", frames)
  host = windows.Split(dataset.map_shard(tmp_path / "s.npz"), seq_len=4, on_device=False)
  ref = windows.Split(frames, seq_len=4, on_device=False)
  batches = windows.epoch_batches(ref, 8, epoch=1, seed=0)
  want = [ref.batch_args(b)[0] for b in batches]
  for prefetch in (0, 1, 3):
    got = [a[0] for a in host.iter_batch_args(batches, prefetch=prefetch)]
    assert len(got) == len(want) == batches.shape[0]
    for g, w in zip(got, want):
      for k in w:
        np.testing.assert_array_equal(np.asarray(g[k]), np.asarray(w[k]))
  dev = windows.Split(frames, seq_len=4)        # on the device the step gathers: (data, idx)
  first = next(dev.iter_batch_args(batches, prefetch=3))
  assert first[0] is dev.data and np.array_equal(np.asarray(first[1]), batches[0])


def test_epoch_order_is_a_pure_function_of_seed_and_epoch():
  s = windows.Split(fake_frames((40, 30, 50)), seq_len=4, on_device=False)
  a = windows.epoch_batches(s, 8, epoch=3, seed=1)
  np.testing.assert_array_equal(a, windows.epoch_batches(s, 8, epoch=3, seed=1))
  assert a.shape == (s.num_windows // 8, 8)
  assert len(np.unique(a)) == a.size and set(a.ravel()) <= set(s.ends)
  assert not np.array_equal(a, windows.epoch_batches(s, 8, epoch=4, seed=1))
  assert not np.array_equal(a, windows.epoch_batches(s, 8, epoch=3, seed=2))
  # balanced sampling: a 1-in-10 class is drawn about as often as the others
  labels = np.where(np.arange(120) % 10 == 0, 1, 0).astype(np.int32)
  s2 = windows.Split(dict(fake_frames((40, 30, 50)), label=labels), seq_len=1, on_device=False)
  draws = windows.epoch_batches(s2, 10, epoch=1, seed=0, balance="sampling")
  frac = np.mean(labels[draws] == 1)
  assert 0.35 < frac < 0.65, frac
  idx, mask = windows.eval_batches(s, 16)
  assert idx.shape[1] == 16 and mask.sum() == s.num_windows
  np.testing.assert_array_equal(idx.ravel()[mask.ravel()], s.ends)


def test_label_noise_is_deterministic_and_targets_the_victim():
  cfg = jconfig.defaults()
  names = action_names(cfg.sim)
  table = splits.action_table(cfg, names)
  victims = np.array([[10, 0, 0, 10], [0, 5, 0, 5], [0, -5, 0, 5], [0, 0, 3, 3], [0, 0, -3, 3],
                      [-8, 0, 0, 8]], np.float32)
  got = [names[i] for i in labels.target_motion_labels(victims, table)]
  assert got == ["forward", "left", "right", "up", "down", "backward"]

  rng = np.random.default_rng(0)
  y = rng.integers(0, len(names), 2000).astype(np.int32)
  vic = rng.normal(size=(2000, 4)).astype(np.float32)
  a = labels.noisy_labels(y, vic, table, 0.3, "random", seed=5)
  np.testing.assert_array_equal(a, labels.noisy_labels(y, vic, table, 0.3, "random", seed=5))
  changed = np.mean(a != y)
  assert 0.25 < changed < 0.35, changed          # 'random' always picks another action
  tm = labels.noisy_labels(y, vic, table, 1.0, "target_motion", seed=5)
  np.testing.assert_array_equal(tm, labels.target_motion_labels(vic, table))
  np.testing.assert_array_equal(labels.noisy_labels(y, vic, table, 0.0, "random", 5), y)


def test_windows_beside_a_bird_weigh_train_bird_weight(tiny_dataset):
  """A frame weighs train.bird_weight where any recorded bird's centre is nearer the drone than
  train.bird_radius_m (closed form on three frames), and only the train split carries it."""
  pos = np.array([[0, 0, 2], [5, 5, 2], [0, 0, 0]], np.float32)
  birds = np.array([[[2.9, 0, 2], [9, 9, 9]], [[5, 5, 8.1], [5, 8.5, 2]], [[0, 3.1, 0], [0, 0, 3]]],
                   np.float32)
  np.testing.assert_array_equal(labels.bird_weights(dict(pos=pos, birds=birds), 4.0, 3.0),
                                [4.0, 1.0, 1.0])
  np.testing.assert_array_equal(labels.bird_weights(dict(pos=pos, birds=birds), 4.0, 3.0, chunk=2),
                                [4.0, 1.0, 1.0])
  man = dataset.manifest(tiny_dataset)
  cfg = splits.with_dataset(tiny(bird_weight=5.0, bird_radius_m=4.0), man)
  loaded = splits.load_splits(cfg, tiny_dataset, man["action_names"], splits=("train", "val"))
  assert "weight" not in loaded["val"].data
  frames = dataset.load_split(tiny_dataset, "train")
  near = np.linalg.norm(frames["birds"] - frames["pos"][:, None], axis=-1).min(1) < 4.0
  assert 0 < near.sum() < len(near), "the test needs frames with and without a bird near"
  np.testing.assert_array_equal(np.asarray(loaded["train"].data["weight"]),
                                np.where(near, 5.0, 1.0))


def test_the_bird_head_learns_how_near_the_birds_are_and_flights_never_see_it(tiny_dataset):
  """model.bird_headings: the targets in closed form (a bird 2 m out at 45 degrees of a drone
  yawed by 90 degrees, one beyond range), carried by the train split only; the head's loss
  joins the step's and trains the head, and the action logits are the model's without it."""
  yaw, pos = np.pi / 2, np.array([1.0, 2.0, 3.0])
  turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])     # by 90 degrees
  bird = pos + turn @ (2.0 * np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0]))
  frames = dict(pos=pos[None], quat=np.array([[np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]]),
                birds=np.stack([bird, pos + [0.0, 0.0, 9.0]])[None])
  np.testing.assert_allclose(labels.bird_nearness(frames, 8, 5.0), [[0, 0.6, 0, 0, 0, 0, 0, 0]],
                             atol=1e-6)
  np.testing.assert_allclose(labels.bird_nearness(frames, 4, 5.0), [[0, 0.6, 0, 0]], atol=1e-6)
  man = dataset.manifest(tiny_dataset)
  cfg = splits.with_dataset(tiny(), man)
  cfg.model.bird_headings = 8
  loaded = splits.load_splits(cfg, tiny_dataset, man["action_names"], splits=("train", "val"))
  assert "bird_nearness" not in loaded["val"].data
  s = loaded["train"]
  np.testing.assert_allclose(np.asarray(s.data["bird_nearness"]),
                             labels.bird_nearness(dataset.load_split(tiny_dataset, "train"), 8,
                                                  cfg.train.bird_aux_range_m))
  assert np.asarray(s.data["bird_nearness"]).any()
  model = models.build_model(cfg.model)
  tx = tstate.make_optimizer(1e-3)
  state = tstate.create_train_state(model, tx, cfg.train.seq_len, 32, 32, seed=0)
  idx = jnp.asarray(s.ends[:8])
  with_head = step_.make_train_step(model, tx, step_.StepConfig(cfg.train.seq_len,
                                                               bird_aux_weight=1.0))
  without = step_.make_train_step(model, tx, step_.StepConfig(cfg.train.seq_len))
  after, a = with_head(jax.tree.map(jnp.copy, state), s.data, idx)
  plain, b = without(jax.tree.map(jnp.copy, state), s.data, idx)
  assert float(a["loss"]) > float(b["loss"]) + 0.1                   # plus a cross-entropy
  moved = lambda new: not np.array_equal(np.asarray(new.params["bird_out"]["kernel"]),
                                         np.asarray(state.params["bird_out"]["kernel"]))
  assert moved(after) and not moved(plain)
  batch = windows.gather(s.data, idx, cfg.train.seq_len)
  depth, victim, prev, odometry, clearance = step_.model_inputs(model, batch)
  logits = model.apply({"params": after.params}, depth, victim, prev, odometry,
                       clearance=clearance)
  sown_logits, sown = model.apply({"params": after.params}, depth, victim, prev, odometry,
                                  clearance=clearance, mutable=[models.BIRDS[0]])
  np.testing.assert_array_equal(np.asarray(logits), np.asarray(sown_logits))
  assert sown[models.BIRDS[0]][models.BIRDS[1]][0].shape == (8, 8)
  bad = tiny_config()
  bad.model.bird_headings, bad.train.mirror_prob = 8, 0.5
  with pytest.raises(ConfigError, match="train.mirror_prob = 0.5: the mirror does not flip the bird"):
    validate_all(bad)


@pytest.mark.slow
def test_the_rules_as_teacher_label_every_split_a_run_learns_and_is_scored_on(tiny_dataset,
                                                                              tmp_path,
                                                                              monkeypatch):
  """train.teacher = "rules": the rule-based pilot's action on each stored frame (given the
  action flown into it) replaces the expert's label in training, validation and evaluation."""
  from jaxnav.expert import rules  # pylint: disable=import-outside-toplevel
  from jaxnav.sim.env import Env  # pylint: disable=import-outside-toplevel
  from jaxnav.evaluation import evaluate as evaluation  # pylint: disable=import-outside-toplevel
  man = dataset.manifest(tiny_dataset)
  cfg = splits.with_dataset(tiny(teacher="rules", epochs=1), man)
  loaded = splits.load_splits(cfg, tiny_dataset, man["action_names"], splits=("train", "val"))
  differ = 0
  for name, split in loaded.items():
    frames = dataset.load_split(tiny_dataset, name)
    by_rules = rules.label_frames(Env(cfg), frames, windows.previous_actions(frames), batch=16)
    np.testing.assert_array_equal(split.true_labels, by_rules)
    differ += int((by_rules != frames["label"]).sum())
  assert differ, "the rules and the expert never differ here: the test would not see a swap"
  workdir = workdir_with(tmp_path / "rules", tiny_dataset)
  loop.train(cfg, workdir, progress=False)
  info = json.loads((workdir / loop.INFO_FILE).read_text())
  assert info["label_histogram"]["train"] == windows.histogram(
      loaded["train"].true_labels[loaded["train"].ends], man["action_names"])
  report = evaluation.evaluate(workdir, "val", num_examples=1, progress=False)
  assert report["teacher"] == "rules"
  assert report["rules_baseline"] == {"accuracy": 1.0, "macro_f1": 1.0}   # it is the teacher
  guarded = splits.load_splits(splits.with_dataset(tiny(teacher="guarded", epochs=1), man),
                               tiny_dataset, man["action_names"], splits=("train",))["train"]
  frames = dataset.load_split(tiny_dataset, "train")
  by_rules = loaded["train"].true_labels
  crash = frames["scores"][np.arange(by_rules.size), by_rules] < -cfg.expert.collision_penalty / 2
  np.testing.assert_array_equal(guarded.true_labels, np.where(crash, frames["label"], by_rules))

  # the dataset's train split joined by a recording of it (as a DAgger round loads them):
  # each part labelled alone, once per process, gives the labels of the whole
  joined = splits.load_splits(cfg, tiny_dataset, man["action_names"], splits=("train",),
                              extra_train=[tiny_dataset])["train"]
  both = dataset.concat_recordings([frames, frames], cfg.data.num_episodes)
  np.testing.assert_array_equal(joined.true_labels, rules.label_frames(
      Env(cfg), both, windows.previous_actions(both), batch=16))
  monkeypatch.setattr(labels, "rules_labels", lambda *a, **k: pytest.fail("labelled again"))
  again = splits.load_splits(cfg, tiny_dataset, man["action_names"], splits=("train",),
                             extra_train=[tiny_dataset])["train"]
  np.testing.assert_array_equal(again.true_labels, joined.true_labels)
  other = splits.with_dataset(tiny(teacher="rules", epochs=1), man)
  other.expert.backoff_m += 0.5                           # the rules read it: labelled again
  with pytest.raises(pytest.fail.Exception, match="labelled again"):
    splits.load_splits(other, tiny_dataset, man["action_names"], splits=("train",))


def test_the_guarded_teacher_keeps_the_rules_action_unless_the_expert_sees_it_collide():
  """Scores of 3 frames x 3 actions: the rules' action scores -60 (a predicted collision under
  a penalty of 50) only on frame 1, so only frame 1 takes the expert's label."""
  scores = np.array([[0.0, -2.0, -60.0], [-60.0, 0.0, -2.0], [-2.0, -60.0, 0.0]])
  by_rules, expert = np.array([1, 0, 0]), np.array([0, 1, 2])
  np.testing.assert_array_equal(labels.guarded_labels(by_rules, expert, scores, 50.0), [1, 1, 0])
  np.testing.assert_array_equal(labels.guarded_labels(by_rules, expert, scores, 200.0), by_rules)


def test_mirror_swaps_sides_and_is_its_own_inverse():
  cfg = tiny_config()
  names = action_names(cfg.sim)
  perm = augment.mirror_permutation(action_table(cfg.sim), names)
  swapped = {names[i]: names[j] for i, j in enumerate(perm)}
  assert swapped["left"] == "right" and swapped["yaw_right"] == "yaw_left"
  assert swapped["forward"] == "forward" and swapped["up"] == "up"
  np.testing.assert_array_equal(perm[perm], np.arange(len(names)))

  rng = np.random.default_rng(0)
  depth = jnp.asarray(rng.random((3, 2, 4, 5, 1)), jnp.float32)
  victim = jnp.asarray(rng.normal(size=(3, 2, 4)), jnp.float32)          # one per frame
  prev, label = jnp.array([-1, 3, 7], jnp.int32), jnp.array([4, 7, 2], jnp.int32)
  odo = jnp.asarray(rng.normal(size=(3, 6)), jnp.float32)
  d, v, p, o, l = augment.mirror_batch(jax.random.PRNGKey(0), depth, victim, prev, odo, label,
                                      perm, 1.0)
  np.testing.assert_array_equal(d, depth[:, :, :, ::-1])                 # columns reversed
  np.testing.assert_array_equal(v[..., 1], -victim[..., 1])
  np.testing.assert_array_equal(v[..., [0, 2, 3]], victim[..., [0, 2, 3]])
  np.testing.assert_array_equal(p, [-1, perm[3], perm[7]])               # unknown stays unknown
  np.testing.assert_array_equal(l, perm[np.asarray(label)])
  # y -> -y: vy, and the roll and yaw rates, change sign
  np.testing.assert_array_equal(o, odo * jnp.array([1, -1, 1, -1, 1, -1]))
  back = augment.mirror_batch(jax.random.PRNGKey(0), d, v, p, o, l, perm, 1.0)
  for a, b in zip(back, (depth, victim, prev, odo, label)):
    np.testing.assert_array_equal(a, b)


def test_mirror_needs_a_mirrored_action_table():
  cfg = tiny(mirror_prob=0.5)
  del cfg.sim.actions["yaw_right"]
  with pytest.raises(jconfig.ConfigError, match="yaw_left.*no left-right mirror"):
    validate_all(cfg)


def test_log_prior_is_the_log_training_frequency():
  lp = labels.log_prior(np.array([0, 0, 0, 1], np.int32), 3)
  np.testing.assert_allclose(lp, np.log([3 / 4, 1 / 4, 0.5 / 4]), rtol=1e-6)


def test_class_weights_are_inverse_frequency():
  w = labels.class_weights(np.array([0, 0, 0, 1, 2, 2], np.int32), 4)
  np.testing.assert_allclose(w, [6 / 9, 6 / 3, 6 / 6, 0.0], rtol=1e-6)


def test_the_parameters_average_follows_its_recurrence_and_is_what_a_run_evaluates():
  """make_optimizer(average_decay=d) keeps a = d a + (1 - d) p after every step, from a = p0
  (a NumPy recurrence over the parameters Adam alone reaches), and evaluated_params returns
  it; without it, the trained parameters."""
  grad = lambda p: {"w": 2.0 * p["w"] - 1.0, "b": jnp.sin(p["b"])}
  p0 = {"w": jnp.array([3.0, -2.0]), "b": jnp.array(0.5)}
  averaged, plain = tstate.make_optimizer(0.1, average_decay=0.8), tstate.make_optimizer(0.1)
  sa, sp = averaged.init(p0), plain.init(p0)
  pa, pp = p0, p0
  want = {k: np.asarray(v, np.float64) for k, v in p0.items()}
  for _ in range(5):
    ua, sa = averaged.update(grad(pa), sa, pa)
    up, sp = plain.update(grad(pp), sp, pp)
    pa, pp = optax.apply_updates(pa, ua), optax.apply_updates(pp, up)
    want = {k: 0.8 * want[k] + 0.2 * np.asarray(pp[k]) for k in want}
  assert_trees_equal(pa, pp)    # the average leaves the updates as they are
  got = tstate.evaluated_params(tstate.TrainState(params=pa, opt_state=sa, step=0, rng=None))
  for k in want:
    np.testing.assert_allclose(np.asarray(got[k]), want[k], rtol=1e-5)
    assert not np.allclose(np.asarray(got[k]), np.asarray(pa[k]))
  assert tstate.evaluated_params(tstate.TrainState(params=pp, opt_state=sp, step=0,
                                                   rng=None)) is pp


# ------------------------------------------------------------------ the step


@pytest.mark.slow
def test_train_step_shapes_and_loss_decreases_on_a_fixed_batch(tiny_dataset):
  cfg = tiny_config()
  frames = dataset.load_split(tiny_dataset, "train")
  s = windows.Split(frames, cfg.train.seq_len)
  cfg.model.num_actions = len(dataset.manifest(tiny_dataset)["action_names"])
  model = models.build_model(cfg.model)
  tx = tstate.make_optimizer(3e-3)
  state = tstate.create_train_state(model, tx, cfg.train.seq_len, 32, 32, seed=0)
  weights = labels.class_weights(s.labels[s.ends], cfg.model.num_actions)
  step = step_.make_train_step(model, tx, step_.StepConfig(cfg.train.seq_len, class_weights=weights))
  idx = jnp.asarray(s.ends[:16])
  losses = []
  for _ in range(25):
    state, out = step(state, s.data, idx)
    losses.append(float(out["loss"]))
  assert out["loss"].shape == () and out["accuracy"].shape == ()
  assert int(state.step) == 25 and state.rng.dtype == jnp.uint32
  assert step._cache_size() == 1                 # traced and compiled once for the whole loop
  assert np.all(np.isfinite(losses)) and losses[-1] < 0.7 * losses[0], losses
  predict = step_.make_predict(model, cfg.train.seq_len)
  logits = step_.predict_split(predict, state.params, s, batch_size=16)
  assert logits.shape == (s.num_windows, cfg.model.num_actions)
  # the unrolled ConvLSTM used for training is DroneActionNet.__call__
  batch = windows.gather(s.data, idx, cfg.train.seq_len)
  depth, victim, prev, _, _ = step_.model_inputs(model, batch)
  assert (np.asarray(prev) >= 0).any()
  ref = jax.jit(model.apply)({"params": state.params}, depth, victim, prev)
  np.testing.assert_allclose(np.asarray(ref), logits[:16], atol=1e-5)
  # prev_action_dropout = 1 hides every previous action: the step equals one on -1 inputs
  hidden = dict(s.data, prev_action=jnp.full_like(s.data["prev_action"], -1))
  drop_all = step_.make_train_step(model, tx, step_.StepConfig(cfg.train.seq_len,
                                                              prev_action_dropout=1.0))
  plain = step_.make_train_step(model, tx, step_.StepConfig(cfg.train.seq_len))
  _, a = drop_all(jax.tree.map(jnp.copy, state), s.data, idx)
  _, b = plain(jax.tree.map(jnp.copy, state), hidden, idx)
  _, c = plain(jax.tree.map(jnp.copy, state), s.data, idx)
  assert float(a["loss"]) == pytest.approx(float(b["loss"]), abs=1e-6)
  assert float(a["loss"]) != pytest.approx(float(c["loss"]), abs=1e-6)
  # the logit-adjusted loss: a constant prior is a softmax shift (same loss), a skewed one is not
  k = cfg.model.num_actions
  shifted = step_.make_train_step(model, tx, step_.StepConfig(
      cfg.train.seq_len, logit_prior=np.full(k, -2.0, np.float32)))
  skewed = step_.make_train_step(model, tx, step_.StepConfig(
      cfg.train.seq_len, logit_prior=np.log(np.linspace(1.0, 9.0, k) / 45.0).astype(np.float32)))
  _, d = shifted(jax.tree.map(jnp.copy, state), s.data, idx)
  _, e = skewed(jax.tree.map(jnp.copy, state), s.data, idx)
  assert float(d["loss"]) == pytest.approx(float(c["loss"]), abs=1e-5)
  assert float(e["loss"]) != pytest.approx(float(c["loss"]), abs=1e-3)
  # change_weight: only windows whose label differs from the action flown last weigh more
  changed = step_.make_train_step(model, tx, step_.StepConfig(cfg.train.seq_len,
                                                             change_weight=4.0))
  assert ((np.asarray(prev) >= 0) & (np.asarray(prev) != np.asarray(batch["label"]))).any()
  _, f = changed(jax.tree.map(jnp.copy, state), s.data, idx)
  assert float(f["loss"]) != pytest.approx(float(c["loss"]), abs=1e-4)
  steady = dict(s.data, prev_action=s.data["label"])
  _, g = changed(jax.tree.map(jnp.copy, state), steady, idx)
  _, h = plain(jax.tree.map(jnp.copy, state), steady, idx)
  assert float(g["loss"]) == pytest.approx(float(h["loss"]), abs=1e-6)
  # the split's loss weights (train.bird_weight): the same weight on every window is a
  # weighted mean equal to the plain loss; a heavier window pulls it toward its own loss
  n = s.data["label"].shape[0]
  _, i = plain(jax.tree.map(jnp.copy, state), dict(s.data, weight=jnp.full(n, 3.0)), idx)
  assert float(i["loss"]) == pytest.approx(float(c["loss"]), abs=1e-5)
  heavy = jnp.ones(n).at[np.asarray(idx)[0]].set(50.0)
  _, j = plain(jax.tree.map(jnp.copy, state), dict(s.data, weight=heavy), idx)
  assert float(j["loss"]) != pytest.approx(float(c["loss"]), abs=1e-4)


# ------------------------------------------------------------------ whole runs


@pytest.fixture(scope="module")
def runs(tiny_dataset, tmp_path_factory):
  """Run A: 2 epochs in one go. Run B: 1 epoch, then resumed (a new train() call) to 2.
  Run C: run A with every split left in its memory-mapped shards, gathered on the host."""
  root = tmp_path_factory.mktemp("runs")
  wd_a = workdir_with(root / "a", tiny_dataset)
  res_a = loop.train(tiny(epochs=2), wd_a, progress=False)
  wd_b = workdir_with(root / "b", tiny_dataset)
  res_b1 = loop.train(tiny(epochs=1), wd_b, progress=False)
  res_b = loop.train(tiny(epochs=2), wd_b, progress=False)
  wd_c = workdir_with(root / "c", tiny_dataset)
  res_c = loop.train(tiny(epochs=2, device_data_max_mb=0), wd_c, progress=False)
  return dict(root=root, a=wd_a, b=wd_b, c=wd_c, res_a=res_a, res_b1=res_b1, res_b=res_b,
              res_c=res_c)


def assert_trees_equal(a, b):
  la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
  assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
  for x, y in zip(la, lb):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def strip_timing(m):
  return {k: v for k, v in m.items() if not k.startswith("time/") and "per_s" not in k}


@pytest.mark.slow
def test_resume_equals_uninterrupted(runs):
  assert runs["res_b1"]["step"] * 2 == runs["res_a"]["step"] == runs["res_b"]["step"]
  assert_trees_equal(runs["res_a"]["state"], runs["res_b"]["state"])
  _, pa, _, _ = checkpoint.load_model(runs["a"], "latest")
  _, pb, _, _ = checkpoint.load_model(runs["b"], "latest")
  assert_trees_equal(pa, pb)
  ma = [strip_timing(m) for m in history.read_metrics(runs["a"] / history.METRICS_FILE)]
  mb = [strip_timing(m) for m in history.read_metrics(runs["b"] / history.METRICS_FILE)]
  assert ma == mb and [m["epoch"] for m in ma] == [1, 2]
  assert {"train/loss", "train/accuracy", "val/accuracy", "val/macro_f1",
          "val/own_accuracy", "val/own_macro_f1"} <= set(ma[0])


@pytest.mark.slow
def test_a_run_keeps_flies_and_resumes_the_average_of_its_parameters(runs, tiny_dataset):
  """train.average_decay: the best checkpoint (what flies) holds the average, and a run
  resumed after an epoch ends where one trained in one go ends, the average included."""
  cfg = lambda epochs: tiny(epochs=epochs, average_decay=0.9)
  whole = loop.train(cfg(2), workdir_with(runs["root"] / "avg", tiny_dataset), progress=False)
  wd = workdir_with(runs["root"] / "avg_resumed", tiny_dataset)
  first = loop.train(cfg(1), wd, progress=False)
  _, best, _, _ = checkpoint.load_model(wd, "best")     # one epoch: the best is its average
  assert_trees_equal(best, tstate.evaluated_params(first["state"]))
  assert not np.allclose(*(np.asarray(jax.tree.leaves(t)[0]) for t in
                           (best, first["state"].params)))
  resumed = loop.train(cfg(2), wd, progress=False)
  assert_trees_equal(whole["state"], resumed["state"])
  assert_trees_equal(tstate.evaluated_params(whole["state"]),
                     tstate.evaluated_params(resumed["state"]))
  _, latest, _, _ = checkpoint.load_model(wd, "latest")    # what --which=latest flies
  assert_trees_equal(latest, tstate.evaluated_params(resumed["state"]))


@pytest.mark.slow
def test_a_split_streamed_from_its_shards_trains_as_one_on_the_device(runs):
  info = json.loads((runs["c"] / loop.INFO_FILE).read_text())
  assert info["data_on_device"] == {"train": False, "val": False}
  assert json.loads((runs["a"] / loop.INFO_FILE).read_text())["data_on_device"]["train"]
  assert_trees_equal(runs["res_a"]["state"].params, runs["res_c"]["state"].params)
  ma = [strip_timing(m) for m in history.read_metrics(runs["a"] / history.METRICS_FILE)]
  mc = [strip_timing(m) for m in history.read_metrics(runs["c"] / history.METRICS_FILE)]
  assert ma == mc


def test_checkpoint_round_trip_reproduces_logits(runs, tiny_dataset):
  model, params, cfg, names = checkpoint.load_model(runs["a"], "latest")
  assert names == dataset.manifest(tiny_dataset)["action_names"]
  assert cfg.model.num_actions == len(names) and cfg.train.seq_len == 4
  assert_trees_equal(params, runs["res_a"]["state"].params)
  s = windows.Split(dataset.load_split(tiny_dataset, "val"), cfg.train.seq_len)
  predict = step_.make_predict(model, cfg.train.seq_len)
  got = step_.predict_split(predict, params, s, 64)
  want = step_.predict_split(predict, runs["res_a"]["state"].params, s, 64)
  np.testing.assert_array_equal(got, want)
  # best = the epoch with the highest val/macro_f1 (the first one on ties)
  hist = history.read_metrics(runs["a"] / history.METRICS_FILE)
  best = max(hist, key=lambda m: m["val/macro_f1"])
  assert checkpoint.load_meta(runs["a"], "best")["epoch"] == best["epoch"]
  checkpoint.load_model(runs["a"], "best")


def test_a_finished_run_is_not_retrained_and_other_configs_are_refused(runs):
  again = loop.train(tiny(epochs=2), runs["a"], progress=False)
  assert again["step"] == runs["res_a"]["step"]
  with pytest.raises(CheckpointError, match="train.learning_rate"):
    loop.train(tiny(epochs=2, learning_rate=0.5), runs["a"], progress=False)


def test_nan_loss_raises_naming_the_step_and_keeps_the_checkpoint(runs, monkeypatch):
  wd = runs["root"] / "nan"
  shutil.copytree(runs["a"], wd, symlinks=True)
  monkeypatch.setattr(losses, "weighted_cross_entropy",
                      lambda logits, labels, w, s=None: jnp.nan * jnp.sum(logits))
  done = runs["res_a"]["step"]
  with pytest.raises(TrainingDiverged, match=f"at step {done + 1} "):
    loop.train(tiny(epochs=3), wd, progress=False)
  meta = checkpoint.load_meta(wd, "latest")
  assert meta["step"] == done and meta["epoch"] == 2
  _, params, _, _ = checkpoint.load_model(wd, "latest")
  assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(params))


# ------------------------------------------------------------------ the command line


def run_train_cli(*args, cwd):
  env = dict(os.environ, PYTHONPATH=str(REPO))
  return subprocess.run([sys.executable, "-m", "jaxnav.train", *args], cwd=cwd, env=env,
                        capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("override,message", [
    ("--config.train.epoch=3", "'train.epoch' (did you mean 'train.epochs'?)"),   # unknown key
    ("--config.train.epochs=abc", "train.epochs"),          # wrong type
])
def test_bad_overrides_fail_before_any_compute(tmp_path, override, message):
  wd = tmp_path / "wd"
  r = run_train_cli(f"--config={REPO / 'configs' / 'default.py'}", f"--workdir={wd}", override,
                    cwd=tmp_path)
  assert r.returncode != 0
  assert message in r.stderr and "Traceback" not in r.stderr, r.stderr
  assert not wd.exists()


def test_a_bad_value_fails_before_any_compute(tmp_path, capsys):
  from jaxnav import cli
  cfg = tiny(class_balance="oversample")
  assert cli.run_cli(lambda: loop.train(cfg, tmp_path / "wd")) == 1
  assert "train.class_balance" in capsys.readouterr().err
  assert not (tmp_path / "wd").exists()


def test_soft_targets_are_the_experts_scores_at_a_temperature(tiny_dataset):
  logits = jnp.array([[2.0, 0.0, -1.0], [0.0, 1.0, 0.5]])
  scores = jnp.array([[0.0, -1.0, -50.0], [-2.0, 0.0, -0.1]])
  labels_ = jnp.argmax(scores, -1)
  cold = losses.score_targets(scores, 1e-3)                       # the argmax, one-hot
  np.testing.assert_allclose(losses.weighted_soft_cross_entropy(logits, cold, labels_, None),
                             losses.weighted_cross_entropy(logits, labels_, None), rtol=1e-5)
  warm = losses.score_targets(scores, 1.0)
  assert float(warm[0, 2]) < 1e-20 and 0.2 < float(warm[1, 2]) < 0.5   # a crash gets none
  # the step learns them: the tiny dataset stores the expert's scores beside each label
  cfg = tiny_config()
  frames = dataset.load_split(tiny_dataset, "train")
  np.testing.assert_array_equal(frames["label"], np.argmax(frames["scores"], -1))
  cfg.model.num_actions = frames["scores"].shape[1]
  s = windows.Split(frames, cfg.train.seq_len)
  model = models.build_model(cfg.model)
  tx = tstate.make_optimizer(3e-3)
  state = tstate.create_train_state(model, tx, cfg.train.seq_len, 32, 32, seed=0)
  idx = jnp.asarray(s.ends[:16])
  hard = step_.make_train_step(model, tx, step_.StepConfig(cfg.train.seq_len))
  soft = step_.make_train_step(model, tx, step_.StepConfig(cfg.train.seq_len, score_temperature=1.0))
  icy = step_.make_train_step(model, tx, step_.StepConfig(cfg.train.seq_len, score_temperature=1e-4))
  _, h = hard(jax.tree.map(jnp.copy, state), s.data, idx)
  _, w = soft(jax.tree.map(jnp.copy, state), s.data, idx)
  _, c = icy(jax.tree.map(jnp.copy, state), s.data, idx)
  assert float(c["loss"]) == pytest.approx(float(h["loss"]), rel=1e-4)
  assert float(w["loss"]) != pytest.approx(float(h["loss"]), rel=1e-3)
  for section, match in (("train", "train.score_temperature"), ("dagger", "dagger.teacher")):
    bad = tiny_config()        # refused before round 0, not when round 1 starts training
    bad.train.score_temperature, bad[section].teacher = 0.5, "rules"
    with pytest.raises(jconfig.ConfigError, match=match):
      jconfig.validate(bad)


def _a_model_beside_the_rules(tiny_dataset):
  """A deterministic tiny model (no dropout) at its init, the train split with the rules' action
  of every frame, and the ends of 16 windows."""
  cfg = tiny_config()
  cfg.model.dropout, cfg.model.prev_action_embed_dim = 0.0, 0     # the loss is then deterministic
  frames = dataset.load_split(tiny_dataset, "train")
  cfg.model.num_actions = int(frames["scores"].shape[1])
  rules_ = labels.rules_labels(cfg, frames)
  s = windows.Split(dict(frames, rules=rules_), cfg.train.seq_len)
  model = models.build_model(cfg.model)
  tx = tstate.make_optimizer(1e-3)
  state = tstate.create_train_state(model, tx, cfg.train.seq_len, 32, 32, seed=0)
  idx = jnp.asarray(s.ends[:16])
  return cfg, frames, rules_, s, model, tx, state, idx


def test_learning_over_the_rules_scores_the_policy_that_flies(tiny_dataset):
  """train.rules_prior: the loss is the CE of what `policies.rules_prior` flies (NumPy closed
  form), predictions score that policy, and the rules' action is mirrored with the frames."""
  cfg, frames, rules_, s, model, tx, state, idx = _a_model_beside_the_rules(tiny_dataset)
  plain = np.asarray(step_.make_predict(model, cfg.train.seq_len)(state.params, s.data, idx))
  over = np.asarray(step_.make_predict(model, cfg.train.seq_len, rules_prior=3.0)(
      state.params, s.data, idx))
  z = plain - plain.max(-1, keepdims=True)
  logp = z - np.log(np.exp(z).sum(-1, keepdims=True))
  expected = logp + 3.0 * np.eye(plain.shape[1])[rules_[np.asarray(idx)]]
  np.testing.assert_allclose(over, expected, atol=1e-5)
  # the loss: CE of that policy
  y = s.labels[np.asarray(idx)]
  q = expected - expected.max(-1, keepdims=True)
  ce = -(q - np.log(np.exp(q).sum(-1, keepdims=True)))[np.arange(len(y)), y]
  hp = step_.StepConfig(cfg.train.seq_len, rules_prior=3.0)
  _, out = step_.make_train_step(model, tx, hp)(jax.tree.map(jnp.copy, state), s.data, idx)
  assert float(out["loss"]) == pytest.approx(float(np.mean(ce)), rel=1e-4)
  # mirrored, the rules' action is the mirror of the one on the frame
  perm = np.arange(cfg.model.num_actions)[::-1].copy()
  b = windows.gather(s.data, idx, cfg.train.seq_len)
  one = jax.nn.one_hot(b["rules"], cfg.model.num_actions)
  *_, mirrored = augment.mirror_batch(jax.random.PRNGKey(0), jnp.zeros((16, 2, 4, 4, 1)),
                                      b["victim"], b["prev_action"], b["odometry"], b["label"],
                                      perm, 1.0, {"rules": one})
  np.testing.assert_array_equal(np.argmax(mirrored["rules"], -1), perm[np.asarray(b["rules"])])
  bad = tiny_config()
  for teacher in ("rules", "guarded"):
    bad.train.rules_prior, bad.train.teacher = 3.0, teacher
    with pytest.raises(jconfig.ConfigError, match="train.teacher"):
      validate_all(bad)
  fed = tiny_config()
  fed.train.rules_prior, fed.model.prev_action_embed_dim = 3.0, 8
  with pytest.raises(jconfig.ConfigError, match="prev_action_embed_dim"):
    validate_all(fed)


def test_the_expected_cost_prices_the_flown_distribution_by_the_experts_scores(tiny_dataset):
  """train.cost_weight: the loss adds sum_a p_a (max scores - scores_a) of the distribution
  that flies (over the rules here), in NumPy closed form, with the class weights' mean."""
  logits = np.array([[2.0, 0.0, -1.0], [0.0, 1.0, 0.5]], np.float32)
  scores = np.array([[0.0, -1.0, -50.0], [-2.0, 0.0, -0.1]], np.float32)
  p = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
  cost = (p * (scores.max(-1, keepdims=True) - scores)).sum(-1)
  y, w = scores.argmax(-1), np.array([1.0, 3.0, 1.0], np.float32)
  assert float(losses.expected_cost(logits, scores, y, None)) == pytest.approx(cost.mean(), rel=1e-5)
  assert float(losses.expected_cost(logits, scores, y, jnp.asarray(w))) == pytest.approx(
      (w[y] * cost).sum() / w[y].sum(), rel=1e-5)
  # in the step: the cross-entropy of what flies over the rules, plus the weight times its cost
  cfg, frames, _, s, model, tx, state, idx = _a_model_beside_the_rules(tiny_dataset)
  over = np.asarray(step_.make_predict(model, cfg.train.seq_len, rules_prior=3.0)(
      state.params, s.data, idx), np.float64)
  q = over - over.max(-1, keepdims=True)
  logp = q - np.log(np.exp(q).sum(-1, keepdims=True))
  sc = np.asarray(frames["scores"], np.float64)[np.asarray(idx)]
  ce = -logp[np.arange(len(idx)), s.labels[np.asarray(idx)]]
  cost = (np.exp(logp) * (sc.max(-1, keepdims=True) - sc)).sum(-1)
  assert cost.max() > 0
  hp = step_.StepConfig(cfg.train.seq_len, rules_prior=3.0, cost_weight=2.0)
  _, out = step_.make_train_step(model, tx, hp)(jax.tree.map(jnp.copy, state), s.data, idx)
  assert float(out["loss"]) == pytest.approx(float(np.mean(ce + 2.0 * cost)), rel=1e-4)
  cfg.train.cost_weight = 2.0
  assert step_.StepConfig.of(cfg.train, s.labels, action_names(cfg.sim),
                             action_table(cfg.sim)).cost_weight == 2.0
  for section, field, value, match in (("train", "teacher", "rules", "train.cost_weight"),
                                       ("train", "label_noise", 0.2, "train.label_noise"),
                                       ("dagger", "teacher", "guarded", "dagger.teacher")):
    bad = tiny_config()           # without the expert's scores, or with its labels corrupted
    bad.train.cost_weight, bad[section][field] = 1.0, value
    with pytest.raises(jconfig.ConfigError, match=match):
      jconfig.validate(bad)


def test_a_model_that_remembers_learns_from_the_clearance_its_flight_would_have(tiny_dataset):
  cfg = tiny_config()
  cfg.model.memory_frames = 4
  cfg.model.num_actions = len(dataset.manifest(tiny_dataset)["action_names"])
  cfg.model.depth_max_m = cfg.camera.max_range_m
  frames = dataset.load_split(tiny_dataset, "train")
  got = splits.load_splits(cfg, tiny_dataset, action_names(cfg.sim), splits=("train",),
                           noisy_train=False)["train"]
  clear = memory.clearance_of_frames(models.memory_spec(cfg.model), spec_of(cfg.camera), frames)
  np.testing.assert_array_equal(np.asarray(got.data["clearance"]), clear)
  assert np.any(clear < cfg.model.memory_range_m)         # the scenery beside the drone shows
  model = models.build_model(cfg.model)
  tx = tstate.make_optimizer(3e-3)
  state = tstate.create_train_state(model, tx, cfg.train.seq_len, 32, 32, seed=0)
  perm = augment.mirror_permutation(action_table(cfg.sim), action_names(cfg.sim))
  step = step_.make_train_step(model, tx, step_.StepConfig(cfg.train.seq_len, mirror=perm,
                                                           mirror_prob=0.5))
  idx = jnp.asarray(got.ends[:16])
  losses_ = []
  for _ in range(15):
    state, out = step(state, got.data, idx)
    losses_.append(float(out["loss"]))
  assert np.all(np.isfinite(losses_)) and losses_[-1] < losses_[0], losses_
  logits = step_.make_predict(model, cfg.train.seq_len)(state.params, got.data, idx)
  batch = windows.gather(got.data, idx, cfg.train.seq_len)
  depth, victim, prev, odo, clearance = step_.model_inputs(model, batch)
  apply = jax.jit(lambda c: model.apply({"params": state.params}, depth, victim, prev, odo,
                                        clearance=c))
  np.testing.assert_allclose(np.asarray(apply(clearance)), np.asarray(logits), atol=1e-5)
  assert not np.allclose(np.asarray(apply(jnp.zeros_like(clearance))), np.asarray(logits))
  # mirrored, the clearance to the left is the clearance to the right
  *_, mirrored = augment.mirror_batch(jax.random.PRNGKey(0), depth, victim, prev, odo,
                                      batch["label"], perm, 1.0, None, clearance)
  np.testing.assert_array_equal(np.asarray(mirrored)[..., [0, 3, 2, 1]], np.asarray(clearance))
  assert clearance.shape == (16, cfg.train.seq_len, 4)    # every frame of the window
  with pytest.raises(ValueError, match="clearance"):
    model.apply({"params": state.params}, depth, victim, prev, odo)
