"""DAgger: the recordings are the model's own flights labelled by the expert, the next round
trains on them, and every step resumes."""

import importlib.util
import json
import pathlib
import re
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import tiny_config

from jaxnav import models, schema
from jaxnav.data import dataset, episodes, recorder
from jaxnav.errors import CheckpointError, ConfigError, DataError
from jaxnav.files import LOCK_FILE, sha256
from jaxnav.pipelines import dagger
from jaxnav.pipelines.config import validate as validate_all
from jaxnav.render import memory
from jaxnav.render.camera import Camera, spec_of
from jaxnav.rollout import flights, policies
from jaxnav.sim.env import Env
from jaxnav.training import checkpoint, loop, splits

pytestmark = pytest.mark.slow   # whole runs and subprocesses: `pytest -m "not slow"` skips them


def _config():
  cfg = tiny_config()
  cfg.train.epochs = 1
  cfg.dagger.rounds = 1
  cfg.dagger.epochs = 1
  return cfg


@pytest.fixture(scope="module")
def dagger_run(tmp_path_factory):
  wd = tmp_path_factory.mktemp("dagger")
  return wd, dagger.run(_config(), wd, progress=False)


def test_round_records_the_models_own_flights_with_the_experts_labels(dagger_run):
  wd, rows = dagger_run
  cfg = _config()
  data = dagger.round_dir(wd, 1) / "data"
  frames = dataset.load_split(data, "train")
  man = dataset.manifest(data)
  assert man["round"] == 1 and man["num_frames"] == frames["label"].shape[0] == rows[1]["recorded_frames"]
  ids = dagger.flown_episodes(cfg)
  assert sorted(np.unique(frames["episode"]).tolist()) == ids.tolist()   # train scenes only

  # What was flown is what the round-0 model flies on its own (closed loop, no noise) ...
  model, params, run_cfg, _ = checkpoint.load_model(wd)
  env = Env(cfg)
  camera = Camera(env)
  pilot = policies.learned_policy(model, params, run_cfg.train.seq_len, camera)
  own = flights.fly(env, ids, [0.0], len(ids), progress=False, policy=pilot)[0]["action"]
  replay = jax.jit(lambda e, a: recorder.replay(env, camera, cfg.seed, e, a))
  for i, e in enumerate(ids):
    sel = frames["episode"] == e
    executed = frames["executed"][sel]
    n = executed.size
    np.testing.assert_array_equal(executed, own[i, :n])
    # ... and every label is the expert's choice from exactly the state recorded (replayed
    # with the flight's actions, padded to one length so it compiles once).
    again = replay(jnp.int32(e), jnp.asarray(own[i]))
    np.testing.assert_allclose(np.asarray(again["pos"])[:n], frames["pos"][sel], atol=1e-5)
    np.testing.assert_array_equal(np.asarray(again["label"])[:n], frames["label"][sel])
  assert 0.0 <= man["expert_agrees"] <= 1.0
  assert man["expert_agrees"] == pytest.approx(np.mean(frames["label"] == frames["executed"]))


def test_next_round_trains_on_the_dataset_and_the_recording(dagger_run):
  wd, rows = dagger_run
  base = json.loads((wd / loop.INFO_FILE).read_text())
  info = json.loads((dagger.round_dir(wd, 1) / loop.INFO_FILE).read_text())
  assert info["extra_train"] == [str(dagger.round_dir(wd, 1) / "data")]
  assert info["windows"]["train"] > base["windows"]["train"]
  assert info["windows"]["val"] == base["windows"]["val"]           # the same held-out scenes
  assert rows[1]["train_frames"] == rows[0]["train_frames"] + rows[1]["recorded_frames"]
  assert [r["round"] for r in rows] == [0, 1]
  for r in rows:
    assert 0.0 <= r["fly_reached_first"] <= 1.0 and 0.0 <= r["val_macro_f1"] <= 1.0
  assert rows[0]["expert_reached_first"] == rows[1]["expert_reached_first"]
  for name in ("rounds.json", "rounds.md", "rounds.png"):
    assert (wd / "dagger" / name).stat().st_size > 0
  assert (wd / "dagger" / "last").resolve() == dagger.round_dir(wd, 1).resolve()
  best = max(rows, key=lambda r: r["fly_reached_first"])["round"]     # first of equals
  assert (wd / "dagger" / "best").resolve() == (dagger.round_dir(wd, 1) if best else wd).resolve()
  # round 1 started from round 0's parameters, not from train.seed's initialisation
  _, p0, _, _ = checkpoint.load_model(wd)
  _, p1, _, _ = checkpoint.load_model(dagger.round_dir(wd, 1))
  diff = jax.tree.leaves(jax.tree.map(lambda a, b: float(jnp.abs(a - b).max()), p0, p1))
  assert 0 < max(diff) < 1.0


def test_rerun_resumes_and_a_changed_recording_is_refused(dagger_run):
  wd, rows = dagger_run
  shards = sorted((dagger.round_dir(wd, 1) / "data").glob("*.npz"))
  stamps = [p.stat().st_mtime_ns for p in shards]
  assert dagger.run(_config(), wd, progress=False) == rows          # nothing redone
  assert [p.stat().st_mtime_ns for p in shards] == stamps
  # nor when the recording names its policy by the run's folder, as older recordings do
  cfg_file = dagger.round_dir(wd, 1) / "data" / "config.json"
  seen = json.loads(cfg_file.read_text())
  cfg_file.write_text(json.dumps(dict(seen, policy=dict(run=wd.name, step=seen["policy"]["step"]))))
  assert dagger.run(_config(), wd, progress=False) == rows
  assert [p.stat().st_mtime_ns for p in shards] == stamps
  # nor when it was recorded by a jaxnav whose config layout was older
  older = dict(seen["data"], **{schema.VERSION_KEY: schema.CONFIG_VERSION - 1})
  cfg_file.write_text(json.dumps(dict(seen, data=older)))
  assert dagger.run(_config(), wd, progress=False) == rows
  assert [p.stat().st_mtime_ns for p in shards] == stamps
  cfg_file.write_text(json.dumps(seen))
  # a recording killed before its manifest, one shard lost: redone byte for byte
  data = dagger.round_dir(wd, 1) / "data"
  digest = sha256(shards[0])
  shards[0].unlink()
  (data / dataset.MANIFEST).unlink()
  assert dagger.run(_config(), wd, progress=False) == rows
  assert sha256(shards[0]) == digest
  cfg = _config()
  cfg.dagger.fly_split = "none"            # scoring otherwise: the recordings stay valid
  assert [r["round"] for r in dagger.run(cfg, wd, progress=False)] == [0, 1]
  cfg.dagger.expert_prob = 0.5
  with pytest.raises(DataError, match="round 1 recorded with another config"):
    dagger.run(cfg, wd, progress=False)


def test_damaged_round_files_are_rebuilt_or_named(dagger_run):
  wd, rows = dagger_run
  data = dagger.round_dir(wd, 1) / "data"
  man, saved = (data / dataset.MANIFEST).read_bytes(), (data / "config.json").read_bytes()
  (data / dataset.MANIFEST).write_bytes(man[:len(man) // 2])          # cut short
  with pytest.raises(DataError, match=re.escape(f"'{data / dataset.MANIFEST}' is damaged")):
    dataset.manifest(data)
  assert dagger.run(_config(), wd, progress=False) == rows            # rebuilt from the shards
  assert (data / dataset.MANIFEST).read_bytes() == man
  (data / "config.json").write_bytes(b"\x00\xffgarbage")
  with pytest.raises(DataError, match=re.escape(f"'{data / 'config.json'}' is damaged") + ".*"
                     + re.escape(f"delete the folder '{data}'")):
    dagger.run(_config(), wd, progress=False)
  (data / "config.json").write_bytes(saved)
  flown = dagger.round_dir(wd, 1) / "fly" / "val.json"
  flown.write_text(flown.read_text()[:50])                            # a kill inside write_text
  assert dagger.run(_config(), wd, progress=False) == rows            # flown again
  assert json.loads(flown.read_text())["which"] == "best"


def test_recordings_join_without_windows_across_them():
  a = dict(episode=np.array([0, 0, 1, 1]), step=np.array([0, 1, 0, 1]), label=np.arange(4))
  b = dict(episode=np.array([1, 1]), step=np.array([2, 3]), label=np.arange(2), extra=np.zeros(2))
  out = dataset.concat_recordings([a, b], num_episodes=10)
  assert out["episode"].tolist() == [0, 0, 1, 1, 11, 11] and set(out) == set(a)
  # frame (1, step 1) then (11, step 2): consecutive steps, but not one episode
  assert dataset.window_ends(out["episode"], out["step"], 2).tolist() == [1, 3, 5]
  with pytest.raises(DataError, match="lacks the fields"):
    dataset.concat_recordings([b, a], num_episodes=10)


@pytest.mark.parametrize("field,value", [("rounds", -1), ("epochs", -2), ("episodes", -1),
                                         ("expert_prob", 1.5), ("fly_split", "train"),
                                         ("teacher", "planner")])
def test_bad_dagger_fields_are_named(field, value):
  cfg = tiny_config()
  cfg.dagger[field] = value
  with pytest.raises(ConfigError, match=f"dagger.{field}"):
    validate_all(cfg)


def test_the_rounds_learn_the_teacher_dagger_teacher_names():
  cfg = tiny_config()
  cfg.train.teacher = "rules"
  assert dagger.round_config(cfg).train.teacher == "rules"          # "same": round 0's
  cfg.dagger.teacher = "expert"
  assert dagger.round_config(cfg).train.teacher == "expert" and cfg.train.teacher == "rules"


def test_fresh_scenes_never_meet_a_dataset_a_tune_or_an_unseen_scene():
  cfg = tiny_config()
  cfg.dagger.scenes, cfg.dagger.episodes = "fresh", 5
  held = set()
  for split in ("train", "val", "test"):
    held |= set(episodes.episode_ids(cfg, split).tolist())
  tune = set(episodes.episode_ids(cfg, "tune").tolist())
  unseen = set(episodes.episode_ids(cfg, "unseen", 1000).tolist())
  rounds = [set(dagger.flown_episodes(cfg, r).tolist()) for r in (1, 2, 3)]
  assert all(len(r) == 5 for r in rounds) and not rounds[0] & rounds[1]
  for r in rounds:
    assert not r & held and not r & tune and not r & unseen
  assert not tune & unseen and not (tune | unseen) & held
  cfg.data.num_episodes = 1 << 28           # the largest dataset: still below every other range
  assert max(episodes.episode_ids(cfg, "test").tolist()) < min(tune)
  cfg.dagger.expert_prob, cfg.dagger.expert_decay = 0.5, 0.5
  assert [dagger.expert_prob(cfg, r) for r in (1, 2, 3)] == [0.5, 0.25, 0.125]


def test_splits_and_episode_counts_a_user_gets_wrong_are_named():
  cfg = tiny_config()
  with pytest.raises(DataError, match="unknown split 'valid'"):
    episodes.episode_ids(cfg, "valid")
  with pytest.raises(DataError, match="the 'val' split holds 2"):
    episodes.episode_ids(cfg, "val", 50)
  with pytest.raises(DataError, match="unseen episodes asked for"):
    episodes.episode_ids(cfg, "unseen", 0)
  cfg.dagger.patience, cfg.dagger.fly_split = 2, "test"     # never choose by the test scenes
  with pytest.raises(ConfigError, match="dagger.patience"):
    validate_all(cfg)
  cfg = tiny_config()
  cfg.dagger.record_over_rules = True                        # over the rules, with no prior
  with pytest.raises(ConfigError, match="set dagger.rules_prior > 0"):
    validate_all(cfg)
  cfg = tiny_config()
  cfg.train.rules_prior, cfg.dagger.rules_prior = 4.0, 2.0   # learned at one weight, flown at another
  with pytest.raises(ConfigError, match="set them equal"):
    validate_all(cfg)
  cfg = tiny_config()
  cfg.dagger.veto = True                                     # a veto with nothing to read
  with pytest.raises(ConfigError, match="set camera.ring_pixels > 0"):
    validate_all(cfg)
  cfg.camera.ring_pixels = 8
  validate_all(cfg)
  cfg = tiny_config()
  cfg.dagger.choose_by = "over_rules"                        # chosen over the rules, never flown
  with pytest.raises(ConfigError, match="dagger.choose_by"):
    validate_all(cfg)


def test_rounds_are_chosen_by_the_pilot_asked_for():
  cfg = tiny_config().dagger
  rows = [dict(round=0, fly_reached_first=0.7, over_rules_reached_first=0.75),
          dict(round=1, fly_reached_first=0.72, over_rules_reached_first=0.74),
          dict(round=2),                                     # not flown (fly_rounds "last")
          dict(round=3, fly_reached_first=0.72, over_rules_reached_first=0.8)]
  assert dagger.judging_key(cfg) == "fly_reached_first"
  assert dagger.best_round(rows, dagger.judging_key(cfg)) == 1   # the first of equals
  cfg.rules_prior, cfg.choose_by = 2.0, "over_rules"
  assert dagger.best_round(rows, dagger.judging_key(cfg)) == 3
  cfg.choose_by, cfg.record_over_rules = "recorded", True       # recorded over the rules
  assert dagger.judging_key(cfg) == "over_rules_reached_first"


def _carry_state():
  """experiments/closed_loop/carry_state.py, what `experiments/gpu_bench.sh gpu_dagger` carries
  from one device call to the next."""
  path = pathlib.Path(__file__).parents[1] / "experiments" / "closed_loop" / "carry_state.py"
  spec = importlib.util.spec_from_file_location("carry_state", path)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  return module


def test_a_run_carried_without_frames_or_finished_latest_checkpoints_resumes_unchanged(
    dagger_run, tmp_path):
  wd, rows = dagger_run
  carry = _carry_state()
  recorded = {p.name: sha256(p) for p in (dagger.round_dir(wd, 1) / "data").glob("*.npz")}
  carry.pack(wd, tmp_path / "state", max_mb=100, part_mb=0.2)
  handed_back = sorted(p.name for p in (tmp_path / "state").iterdir())   # plain files, one folder
  assert handed_back[0] == carry.MANIFEST and len(handed_back) >= 3     # the tar cut in parts
  run = tmp_path / "moved"           # another folder, as on another machine
  carry.restore(tmp_path / "state", run)
  kept = [p.relative_to(run) for p in run.rglob("*")]
  assert kept and not [p for p in kept if p.suffix == ".npz" or "latest" in p.parts]
  assert (run / "dagger" / "last").resolve() == dagger.round_dir(run, 1).resolve()
  # Both trainings finished, so neither is trained again (none could resume: their latest
  # checkpoints stayed behind); the recording is flown again from round 0's best, byte for byte.
  metrics = [(r / loop.METRICS_FILE).read_bytes() for r in (run, dagger.round_dir(run, 1))]
  assert dagger.run(_config(), run, progress=False) == rows
  assert {p.name: sha256(p) for p in (dagger.round_dir(run, 1) / "data").glob("*.npz")} == recorded
  assert [(r / loop.METRICS_FILE).read_bytes() for r in (run, dagger.round_dir(run, 1))] == metrics
  assert not (run / "checkpoints" / "latest").exists()
  cfg = _config()
  cfg.model.head_hidden *= 2                    # and a finished run of another config is refused
  with pytest.raises(CheckpointError, match="different config"):
    dagger.run(cfg, run, progress=False)


def test_a_carried_state_missing_or_damaged_in_a_part_is_refused(tmp_path):
  carry = _carry_state()
  (tmp_path / "run" / "sub").mkdir(parents=True)
  (tmp_path / "run" / "sub" / "trained.json").write_text("{}" * 5000)
  carry.pack(tmp_path / "run", tmp_path / "state", max_mb=1, part_mb=0.004)
  parts = sorted((tmp_path / "state").glob(carry.PARTS + ".*"))
  assert len(parts) >= 3
  parts[1].write_bytes(parts[1].read_bytes()[:-1] + b"x")
  with pytest.raises(SystemExit, match="state.tar.01' is damaged"):
    carry.restore(tmp_path / "state", tmp_path / "moved")
  parts[1].unlink()
  with pytest.raises(SystemExit, match="state.tar.01' is missing"):
    carry.restore(tmp_path / "state", tmp_path / "moved")
  assert not (tmp_path / "moved").exists()       # nothing half restored
  with pytest.raises(SystemExit, match="over --max_mb=0.001"):
    carry.pack(tmp_path / "run", tmp_path / "state2", max_mb=0.001)


def test_fresh_rounds_stop_when_the_val_flights_stop_improving(dagger_run, tmp_path):
  cfg = _config()
  cfg.dagger.update(dict(scenes="fresh", episodes=3, rounds=3, patience=1, fly_split="val"))
  # Round 0 is the fixture's (the dagger section changes nothing round 0 trains or flies), so
  # its copy is resumed, and only the fresh rounds are recorded, trained and flown here.
  shutil.copytree(dagger_run[0], tmp_path, dirs_exist_ok=True, symlinks=True,
                  ignore=shutil.ignore_patterns("dagger", LOCK_FILE))
  rows = dagger.run(cfg, tmp_path, progress=False)
  assert rows[0] == dagger_run[1][0]
  ran = [r["round"] for r in rows]
  assert ran[0] == 0 and len(ran) >= 2
  best = [max(r["fly_reached_first"] for r in rows[:i]) for i in range(1, len(rows))]
  gains = [rows[i]["fly_reached_first"] > best[i - 1] for i in range(1, len(rows))]
  assert all(gains[:-1]) and (not gains[-1] or len(rows) == 4)   # stopped after one without a gain
  for r in rows[1:]:
    frames = dataset.load_split(dagger.round_dir(tmp_path, r["round"]) / "data", "train")
    assert (np.unique(frames["episode"]) >= episodes.FRESH_BASE).all()
    np.testing.assert_array_equal(frames["label"], np.argmax(frames["scores"], -1))
  movie = (tmp_path / "dagger" / "last" / "fly" / "val.mp4")
  assert movie.is_file() and movie.stat().st_size > 1000


def test_a_model_that_remembers_records_and_flies_beside_rules_that_remember(tmp_path, tiny_dataset):
  cfg = _config()
  cfg.model.memory_frames = 4
  (tmp_path / "dataset").symlink_to(tiny_dataset, target_is_directory=True)
  rows = dagger.run(cfg, tmp_path, progress=False)
  assert [r["round"] for r in rows] == [0, 1] and rows[1]["recorded_frames"] > 0
  # a round trains on the clearance of its recording's frames, each episode replayed alone
  data = dagger.round_dir(tmp_path, 1) / "data"
  recording = dataset.load_split(data, "train")
  clear = memory.clearance_of_frames(models.memory_spec(cfg.model), spec_of(cfg.camera), recording)
  cfg.model.num_actions = len(dataset.manifest(tiny_dataset)["action_names"])
  train = splits.load_splits(cfg, tiny_dataset, dataset.manifest(tiny_dataset)["action_names"],
                             splits=("train",), noisy_train=False, extra_train=[data])["train"]
  np.testing.assert_array_equal(np.asarray(train.data["clearance"])[-len(clear):], clear)
  assert np.any(clear < cfg.model.memory_range_m)
  # the rules of its flights remembered as it did (their own cached flights)
  cached = sorted(p.name for p in (tiny_dataset / "flights").glob("rules-memory-4-4-4-0.75-5-*.npz"))
  assert cached, sorted(p.name for p in (tiny_dataset / "flights").iterdir())
  report = json.loads((tmp_path / "fly" / f"{cfg.dagger.fly_split}.json").read_text())
  assert report["memory"]["frames"] == 4 and report["memory"]["directions"] == 4
