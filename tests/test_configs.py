"""Config files and sweeps: every config loads and validates; a 2-run sweep writes its table."""

import csv
import pathlib

import pytest

from conftest import tiny_config
from jaxnav import config as jconfig
from jaxnav import schema
from jaxnav.data.episodes import split_of_episodes
from jaxnav.pipelines import sweep

CONFIGS = pathlib.Path(__file__).resolve().parents[1] / "configs"


@pytest.mark.parametrize("name", ["default", "paper", "gpu", "gpu_large", "gpu_dagger"])
def test_config_files_load_and_validate(name):
  path = CONFIGS / f"{name}.py"
  cfg = jconfig.load_config_file(path)
  jconfig.validate(cfg)
  text = path.read_text()
  assert f"--config=configs/{name}.py" in text, "the docstring gives the command that uses it"


def test_paper_config_matches_the_paper():
  cfg = jconfig.load_config_file(CONFIGS / "paper.py")
  splits = split_of_episodes(cfg.data.num_episodes, cfg.data.split_fractions)
  frames = {k: len(v) * cfg.data.steps_per_episode for k, v in splits.items()}
  half = cfg.data.steps_per_episode / 2                # the closest whole number of episodes
  assert abs(frames["train"] - 4540) <= half and abs(frames["val"] - 1310) <= half
  assert frames["test"] > 0
  assert (cfg.model.backbone, cfg.train.seq_len, cfg.train.batch_size) == ("mobilenet_v3_small", 10, 32)
  assert (cfg.train.learning_rate, cfg.train.epochs) == (1e-4, 80)


@pytest.mark.parametrize("name,count", [("ablation", 4), ("seq_len", 4), ("label_noise", 7),
                                        ("paper_recipe", 3), ("coords", 2), ("onsets", 2),
                                        ("memory", 2), ("capacity", 2),
                                        ("history", 7), ("inputs", 4), ("teacher", 4),
                                        ("readout", 3)])
def test_sweep_files_apply_to_every_config(name, count):
  runs = sweep.load_sweep(CONFIGS / "sweeps" / f"{name}.py")
  assert len(runs) == count
  assert f"--sweep=configs/sweeps/{name}.py" in (CONFIGS / "sweeps" / f"{name}.py").read_text()
  for base in ("default", "paper", "gpu"):
    cfg = jconfig.load_config_file(CONFIGS / f"{base}.py")
    for overrides in runs:
      jconfig.validate(sweep.apply_overrides(cfg, overrides))


def test_sweep_overrides_are_checked():
  assert sweep.expand({"a.b": [1, 2], "c.d": ["x"]}) == [{"a.b": 1, "c.d": "x"}, {"a.b": 2, "c.d": "x"}]
  cfg = tiny_config()
  with pytest.raises(jconfig.ConfigError, match="train.lr"):
    sweep.apply_overrides(cfg, {"train.lr": 0.1})
  with pytest.raises(jconfig.ConfigError, match="train.epochs"):
    sweep.apply_overrides(cfg, {"train.epochs": "many"})
  with pytest.raises(jconfig.ConfigError, match="label_noise_mode"):
    sweep.run_sweep(cfg, [{"train.label_noise_mode": "flip"}], "/nonexistent/never-created")


@pytest.mark.slow
def test_sweep_of_two_tiny_runs_writes_the_table(tiny_dataset, tmp_path):
  cfg = tiny_config()
  cfg.train.epochs = 1
  runs = [{"train.label_noise": 0.0}, {"train.label_noise": 0.5, "train.seq_len": 2}]
  shared = tmp_path / "datasets" / sweep.dataset_key(cfg)     # both runs: the same data sections
  shared.parent.mkdir(parents=True)
  shared.symlink_to(tiny_dataset, target_is_directory=True)
  rows = sweep.run_sweep(cfg, runs, tmp_path, title="tiny", progress=False)
  assert [r["status"] for r in rows] == ["done", "done"]
  with (tmp_path / "results.csv").open() as f:
    table = list(csv.DictReader(f))
  assert [r["run"] for r in table] == ["00_label_noise=0.0", "01_label_noise=0.5,seq_len=2"]
  for r in table:
    assert 0.0 <= float(r["final/val_accuracy"]) <= 1.0 and float(r["best/val_macro_f1"]) >= 0
    # every run flew the val episodes in closed loop, beside the expert
    assert 0.0 <= float(r["fly/reached_first"]) <= 1.0 and r["fly/expert_reached_first"] != ""
  assert table[0]["fly/expert_reached_first"] == table[1]["fly/expert_reached_first"]
  md = (tmp_path / "results.md").read_text()
  assert "| 01_label_noise=0.5,seq_len=2 |" in md and "best/val_macro_f1" in md
  for r in rows:
    run_dir = tmp_path / "runs" / r["run"]
    assert (run_dir / "dataset").resolve() == tiny_dataset.resolve()
    assert (run_dir / "checkpoints" / "best").is_dir() and (run_dir / "fly" / "val.png").is_file()
  # resuming with another base config is refused before any compute, naming what changed
  cfg.train.learning_rate = 0.5
  with pytest.raises(jconfig.ConfigError, match="train.learning_rate"):
    sweep.run_sweep(cfg, runs, tmp_path, title="tiny", progress=False)


def test_every_field_is_declared_once_with_a_meaning_and_a_check():
  cfg = jconfig.defaults()
  jconfig.validate(cfg)                                  # the defaults pass their own checks
  paths = [s.path(f.name) for s in jconfig.SECTIONS for f in s.fields]
  assert len(paths) == len(set(paths))
  for s in jconfig.SECTIONS:
    for f in s.fields:
      assert f.doc, f"{s.path(f.name)} has no meaning"
      assert f.check is not None or f.free_form, f"{s.path(f.name)} has no check"
  text = jconfig.describe()
  assert "`data.num_episodes`" in text and "`model.depth_max_m`" in text and "set by jaxnav" in text


def test_validation_names_every_bad_field_with_the_nearest_name():
  cfg = jconfig.defaults()
  cfg.data.num_episodes = 0
  cfg.camera.fovy_deg = 200.0
  cfg.expert.policy = "pilots"
  with pytest.raises(jconfig.ConfigError) as e:
    jconfig.validate(cfg)
  for line in ("data.num_episodes = 0: must be an integer in [1, 268435456]",
               "camera.fovy_deg = 200.0: must be a number in (0, 180)",
               "expert.policy = 'pilots': must be one of 'pilot', 'planner'"):
    assert line in str(e.value)
  bad = cfg.to_dict()
  bad["data"]["num_episode"] = 3
  with pytest.raises(jconfig.ConfigError, match="'data.num_episode' \\(did you mean 'data.num_episodes'\\?\\)"):
    jconfig.validate(schema.load(schema.dump(bad)))
  with pytest.raises(jconfig.ConfigError, match="override 'camera.max_range': unknown config field \\(did you mean 'camera.max_range_m'"):
    jconfig.override(jconfig.defaults(), {"camera.max_range": 5.0})


def test_saved_configs_carry_their_version_and_migrate():
  cfg = jconfig.defaults()
  text = schema.dump(cfg)
  assert f'"{schema.VERSION_KEY}": {schema.CONFIG_VERSION}' in text
  assert schema.differences(schema.load(text), cfg) == []
  old = cfg.to_dict()                       # version 0: before the model held its contract
  for k in ("depth_max_m", "victim_scale_m", "odometry_scale", "victim_change_gain"):
    del old["model"][k]
  old["camera"]["max_range_m"] = 8.0
  migrated = schema.load(__import__("json").dumps(old))
  assert migrated.model.depth_max_m == 8.0 and migrated.model.victim_scale_m == 20.0
  ringed = cfg.to_dict()                    # version 6: a model read a ring of four, or none
  del ringed["camera"]["ring_directions"]
  for was, now in ((True, 4), (False, 0)):
    ringed["model"]["ring"] = was
    migrated = schema.load(__import__("json").dumps({schema.VERSION_KEY: 6, **ringed}))
    assert migrated.model.ring == now and migrated.camera.ring_directions == 4
  for k in ("ego_motion", "frame_dt_s"):     # version 14: no model took its motion out
    del ringed["model"][k]
  ringed["sim"]["control_dt_s"] = 0.05
  migrated = schema.load(__import__("json").dumps({schema.VERSION_KEY: 14, **ringed}))
  assert migrated.model.ego_motion is False and migrated.model.frame_dt_s == 0.05
  ringed["sim"]["control_dt_s"] = 0.1
  del ringed["model"]["clearance_change"]   # version 7: a model read the last clearance only
  migrated = schema.load(__import__("json").dumps({schema.VERSION_KEY: 7, **ringed}))
  assert migrated.model.clearance_change is False
  del ringed["dagger"]["veto"]              # version 9: a run's flights had no veto
  migrated = schema.load(__import__("json").dumps({schema.VERSION_KEY: 9, **ringed}))
  assert migrated.dagger.veto is False
  del ringed["dagger"]["choose_by"]         # version 8: rounds chosen by the pilot recorded
  migrated = schema.load(__import__("json").dumps({schema.VERSION_KEY: 8, **ringed}))
  assert migrated.dagger.choose_by == "recorded" and migrated.dagger.veto is False
  newer = __import__("json").dumps({schema.VERSION_KEY: schema.CONFIG_VERSION + 1, **old})
  with pytest.raises(jconfig.ConfigError, match="newer than this jaxnav"):
    schema.load(newer, "'run/config.json'")


@pytest.mark.parametrize("fields,message", [
    ({"camera.width": 3000, "camera.height": 3000}, "lower camera.width / camera.height or data.worlds_per_batch"),
    ({"data.num_episodes": 1}, "gives the val split no episode"),
    ({"train.seq_len": 50}, "train.seq_len = 50: longer than an episode"),
    ({"train.batch_size": 4000}, "train.batch_size = 4000: the 3 train episodes hold at most"),
])
def test_impossible_runs_are_refused_before_any_compute(fields, message, tmp_path, monkeypatch):
  from jaxnav.data import config as data_config
  from jaxnav.training import loop
  # The memory check compares against this machine's memory: pin it to 1 GiB, so the
  # 3000x3000 camera is refused on any machine (and never recorded on a large one).
  monkeypatch.setattr(data_config, "physical_memory_bytes", lambda: 2**30)
  cfg = jconfig.override(tiny_config(), fields)
  with pytest.raises(jconfig.ConfigError, match=message.replace("(", "\\(").replace(")", "\\)")):
    loop.train(cfg, tmp_path / "wd", progress=False)
  assert not (tmp_path / "wd").exists()            # nothing generated, nothing written
