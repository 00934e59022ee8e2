"""Data engine: config errors, scene structure, determinism, splits, replay, resume, damaged files."""

import json
import shutil

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from conftest import tiny_config
from jaxnav import config as jconfig
from jaxnav.data import dataset, episodes, recorder
from jaxnav.data.episodes import split_of_episodes
from jaxnav.data.generate import generate
from jaxnav.errors import DataError
from jaxnav.files import sha256
from jaxnav.data.shards import map_npz, read_npz, write_npz
from jaxnav.render.camera import Camera, check_overflow, overflow_summary
from jaxnav.scene import layout as L
from jaxnav.sim import config as sim_config
from jaxnav.sim import mjcf


# ----------------------------------------------------------------- config errors

@pytest.mark.parametrize("field,value,needle", [
    ("scene.num_trees", -3, "scene.num_trees"),
    ("camera.fovy_deg", 180.0, "camera.fovy_deg"),
    ("camera.fovy_deg", 0.0, "camera.fovy_deg"),
    ("camera.width", 0, "camera.width"),
    ("sim.control_dt_s", 0.015, "whole multiple"),
    ("data.split_fractions", (0.5, 0.5, 0.5), "data.split_fractions"),
    ("scene.bird_speed_mps", (5.0, 1.0), "scene.bird_speed_mps"),
    ("expert.bird_resume_m", -0.5, "expert.bird_resume_m"),
    ("expert.route_cell_m", -0.5, "expert.route_cell_m"),
    ("expert.route_cell_m", 0.01, "at most 1000 cells"),
    ("expert.memory", "label", "expert.memory"),
    ("expert.bird_prediction", "curved", "expert.bird_prediction"),
])
def test_impossible_values_name_the_field(field, value, needle):
  cfg = jconfig.defaults()
  section, key = field.split(".")
  cfg[section][key] = value
  with pytest.raises(jconfig.ConfigError, match=needle.replace(".", r"\.")):
    jconfig.validate(cfg)


def test_unknown_field_suggests_the_right_one():
  cfg = jconfig.defaults()
  cfg.scene.num_tress = 5
  with pytest.raises(jconfig.ConfigError, match=r"scene\.num_tress.*scene\.num_trees"):
    jconfig.validate(cfg)


def test_action_table_missing_field_and_extension():
  cfg = jconfig.defaults()
  del cfg.sim.actions.left["vy_mps"]
  with pytest.raises(jconfig.ConfigError, match=r"sim\.actions\.left.*vy_mps"):
    jconfig.validate(cfg)
  cfg = jconfig.defaults()
  cfg.sim.actions.forward_left = sim_config.default_actions().forward
  cfg.sim.actions.forward_left.vy_mps = 1.5
  jconfig.validate(cfg)
  assert "forward_left" in sim_config.action_names(cfg.sim)
  assert sim_config.action_table(cfg.sim).shape == (10, 4)


# ----------------------------------------------------------------- scene

def test_default_scene_has_540_objects_and_compiles():
  cfg = jconfig.defaults()
  layout = L.SceneLayout.from_config(cfg.scene)
  assert layout.num_objects == 540
  m = mujoco.MjModel.from_xml_string(mjcf.build_mjcf(layout, cfg))
  assert m.nmocap == cfg.scene.num_birds + 1 and m.nu == 4
  assert np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)


@pytest.mark.slow
def test_exported_scene_opens_in_mujoco_and_matches(tiny_dataset):
  cfg = tiny_config()
  path = tiny_dataset / "scenes" / "episode_00000.xml"
  m = mujoco.MjModel.from_xml_path(str(path))
  from jaxnav.sim.env import Env
  env = Env(cfg)
  scene = episodes.scene_sampler(env, cfg.seed)(jnp.int32(0))
  np.testing.assert_allclose(m.geom_pos[env.obstacle_geoms], np.asarray(scene.geom_pos), atol=1e-6)
  np.testing.assert_allclose(m.geom_size[env.obstacle_geoms], np.asarray(scene.geom_size), atol=1e-6)
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  np.testing.assert_allclose(d.qpos[:3], np.asarray(scene.start_pos), atol=1e-6)


def test_victims_start_out_of_camera_range():
  cfg = jconfig.defaults()
  from jaxnav.scene.randomize import sample_scene
  layout = L.SceneLayout.from_config(cfg.scene)
  scenes = jax.jit(jax.vmap(lambda k: sample_scene(k, layout, cfg.scene, cfg.sim)))(
      jax.random.split(jax.random.PRNGKey(1), 16))
  dist = np.linalg.norm(np.asarray(scenes.victims[:, 0, :2] - scenes.start_pos[:, :2]), axis=-1)
  assert np.all(dist > cfg.camera.max_range_m)
  assert np.all(np.abs(np.asarray(scenes.geom_pos[..., :2])) <= cfg.scene.area_m / 2 + 1e-3 + 6.0)


def test_no_bird_starts_near_the_drone_and_nothing_else_moves():
  """`scene.birds_keep_out`: birds start out of the start's free circle as the obstacles do;
  off (datasets made before it), the same scenes as before, a bird near the start included."""
  from jaxnav.scene.randomize import sample_scene
  cfg = jconfig.defaults()
  cfg.scene.area_m, cfg.scene.num_birds = 12.0, 40      # crowded: birds land near the start

  def scenes(keep_out):
    cfg.scene.birds_keep_out = keep_out
    layout = L.SceneLayout.from_config(cfg.scene)
    return jax.jit(jax.vmap(lambda k: sample_scene(k, layout, cfg.scene, cfg.sim)))(
        jax.random.split(jax.random.PRNGKey(3), 8))

  kept, old = scenes(True), scenes(False)

  def room(s):                                          # horizontal gap to the free circle
    d = np.linalg.norm(np.asarray(s.bird_pos[..., :2] - s.start_pos[:, None, :2]), axis=-1)
    return d - np.asarray(s.bird_radius) - cfg.scene.keepout_m

  assert room(kept).min() >= -1e-4 and room(old).min() < -1.0
  moved = np.any(np.asarray(kept.bird_pos != old.bird_pos), axis=-1)
  np.testing.assert_array_equal(moved, room(old) < 0)   # only the birds that were inside
  for field in ("geom_pos", "geom_size", "start_pos", "victims", "bird_heading", "bird_speed", "bird_radius"):
    np.testing.assert_array_equal(np.asarray(getattr(kept, field)), np.asarray(getattr(old, field)))


# ----------------------------------------------------------------- dataset

def test_dataset_fields_and_ranges(tiny_dataset):
  cfg = tiny_config()
  man = dataset.manifest(tiny_dataset)
  train = dataset.load_split(tiny_dataset, "train")
  n = train["label"].shape[0]
  assert train["depth_mm"].dtype == np.uint16 and train["depth_mm"].shape == (n, 32, 32)
  assert train["depth_mm"].max() <= cfg.camera.max_range_m * 1000
  assert (train["depth_mm"] == 0).any() and (train["depth_mm"] > 0).any()
  for k in ("victim", "pos", "quat", "vel", "cam_pos", "cam_mat", "birds", "intrinsics"):
    assert np.all(np.isfinite(train[k])), k
  # victim vector = heading-frame drone->victim, last entry its length (eq. 1)
  np.testing.assert_allclose(np.linalg.norm(train["victim"][:, :3], axis=-1), train["victim"][:, 3],
                             rtol=1e-5)
  assert sum(man["label_counts"].values()) == man["num_frames"]
  assert man["num_objects"] == 27
  assert (tiny_dataset / "overview.png").stat().st_size > 10_000
  # every frame drew every geom in view: none was past camera.candidates
  assert train["render_overflow"].shape == (n, 4) and not train["render_overflow"].any()
  assert man["render_overflow"]["share"] == 0.0


def test_overflow_summary_names_the_candidates_that_keep_every_geom():
  counts = np.zeros((1000, 4), np.int32)
  assert check_overflow(overflow_summary(counts, (4, 8, 8, 8)), "x") is None
  counts[:5] = (0, 3, 0, 0)                                  # 0.5% of frames: a warning
  summary = overflow_summary(counts, (4, 8, 8, 8))
  assert summary["max_dropped"] == [0, 3, 0, 0] and summary["suggested"][1] >= 11
  assert "camera.candidates" in check_overflow(summary, "x")
  counts[:50] = (2, 0, 0, 0)                                 # 5%: refused
  with pytest.raises(DataError, match="camera.candidates"):
    check_overflow(overflow_summary(counts, (4, 8, 8, 8)), "x")
  # the ring's views keep a budget of their own, and their warning names it
  counts[:] = 0
  counts[:3] = (0, 0, 2, 0)
  warning = check_overflow(overflow_summary(counts, (4, 8, 8, 8), "ring_candidates"), "x")
  assert "ring's views" in warning and '--config.camera.ring_candidates="(4, 8, 12, 8)"' in warning


@pytest.mark.slow
def test_a_camera_that_drops_geometry_fails_at_its_first_batch(tmp_path):
  cfg = tiny_config()
  cfg.camera.candidates = (1, 1, 1, 1)
  with pytest.raises(DataError, match=r"batch 0 .*--config\.camera\.candidates="):
    generate(cfg, tmp_path / "dataset", progress=False)
  assert not list((tmp_path / "dataset").glob("*.npz"))     # nothing written for it


def test_splits_are_disjoint_by_episode(tiny_dataset):
  man = dataset.manifest(tiny_dataset)
  seen = {}
  for split in dataset.SPLITS:
    frames = dataset.load_split(tiny_dataset, split)
    eps = set(np.unique(frames["episode"]).tolist())
    assert eps == set(man["splits"][split])
    for other, other_eps in seen.items():
      assert not eps & other_eps, (split, other)
    seen[split] = eps
  r = split_of_episodes(45, (0.7, 0.2, 0.1))
  assert [len(v) for v in r.values()] == [31, 9, 5]


def test_windows_never_cross_episodes():
  episode = np.array([0, 0, 0, 1, 1, 1, 1, 2])
  step = np.array([0, 1, 2, 0, 1, 2, 3, 0])
  assert dataset.window_ends(episode, step, 3).tolist() == [2, 5, 6]
  assert dataset.window_ends(episode, step, 1).tolist() == list(range(8))


def test_replay_reproduces_trajectory_and_frames(tiny_dataset):
  cfg = tiny_config()
  from jaxnav.sim.env import Env
  env = Env(cfg)
  camera = Camera(env)
  frames = dataset.load_split(tiny_dataset, "val")
  ep = int(frames["episode"][0])
  sel = frames["episode"] == ep
  replayed = jax.jit(lambda a: recorder.replay(env, camera, cfg.seed, ep, a))(jnp.asarray(frames["executed"][sel]))
  np.testing.assert_allclose(np.asarray(replayed["pos"]), frames["pos"][sel], atol=1e-5)
  # The single-world replay program fuses differently from the batched generator, so a
  # pixel may round to the neighbouring millimetre; nothing more.
  diff = np.abs(np.asarray(replayed["depth_mm"]).astype(int) - frames["depth_mm"][sel])
  assert diff.max() <= 1 and np.mean(diff > 0) < 1e-3
  np.testing.assert_allclose(np.asarray(replayed["birds"]), frames["birds"][sel], atol=1e-5)


def test_expert_labels_are_its_own_actions(tiny_dataset):
  frames = dataset.load_split(tiny_dataset, "train")
  noise = np.mean(frames["label"] != frames["executed"])
  assert 0.0 < noise < 0.3  # executed-action noise 0.1: perturbed but labelled with the expert's choice
  # the expert makes progress toward its victims: its time-to-go (turn, climb, fly; the
  # default speeds) falls over an episode
  cfg = tiny_config()
  v = frames["victim"].astype(np.float64)
  to_go = (np.linalg.norm(v[:, :2], axis=1) / 3.0 + np.abs(np.arctan2(v[:, 1], v[:, 0])) / np.radians(60)
           + np.abs(v[:, 2] + cfg.sim.goal_height_m) / 1.0)
  first, last = frames["step"] == 0, frames["step"] == frames["step"].max()
  assert to_go[last].mean() < to_go[first].mean() - 0.5


@pytest.mark.slow
def test_same_config_gives_identical_bytes_and_resumes(tiny_dataset, tmp_path):
  out = tmp_path / "again"
  # A run killed after its first batch: batch 0 complete, batch 1 left a partial shard behind.
  out.mkdir()
  for f in ["config.json", "batch-00000.json"] + [s["file"] for s in dataset.manifest(tiny_dataset)["shards"]
                                                  if s["file"].endswith("00000.npz")]:
    shutil.copy(tiny_dataset / f, out / f)
  (out / "val-00001.npz.tmp").write_bytes(b"partial")
  man = generate(tiny_config(), out, progress=False)
  ref = dataset.manifest(tiny_dataset)
  assert [s["sha256"] for s in man["shards"]] == [s["sha256"] for s in ref["shards"]]
  for s in ref["shards"]:
    assert sha256(out / s["file"]) == s["sha256"]


def test_refuses_foreign_or_mismatched_workdir(tiny_dataset, tmp_path):
  foreign = tmp_path / "mine"
  foreign.mkdir()
  (foreign / "notes.txt").write_text("my thesis")
  with pytest.raises(DataError, match="not a jaxnav dataset"):
    generate(tiny_config(), foreign, progress=False)
  assert (foreign / "notes.txt").read_text() == "my thesis"
  other = tiny_config()
  other.seed = 123
  with pytest.raises(DataError, match="different config"):
    generate(other, tiny_dataset, progress=False)
  dangling = tmp_path / "dataset"
  dangling.symlink_to("../gone/dataset")
  with pytest.raises(DataError, match="does not exist"):
    generate(tiny_config(), dangling, progress=False)


def test_a_dataset_saved_before_configs_had_a_version_resumes(tiny_dataset, tmp_path):
  copy = tmp_path / "old"
  shutil.copytree(tiny_dataset, copy)
  before = {p.name: p.read_bytes() for p in copy.glob("*.npz")}
  saved = json.loads((copy / "config.json").read_text())
  del saved["config_version"]                           # layout version 0: migrated on reading
  (copy / "config.json").write_text(json.dumps(saved))
  generate(tiny_config(), copy, progress=False)         # the same config: resumed, nothing redone
  assert {p.name: p.read_bytes() for p in copy.glob("*.npz")} == before
  del saved["expert"]["bird_resume_m"]                  # a field this layout has and it lacks
  (copy / "config.json").write_text(json.dumps(saved))
  with pytest.raises(DataError, match="different config"):
    generate(tiny_config(), copy, progress=False)


def test_damaged_and_partial_shards_are_rejected(tiny_dataset, tmp_path):
  copy = tmp_path / "copy"
  shutil.copytree(tiny_dataset, copy)
  shard = dataset.manifest(copy)["shards"][0]["file"]
  data = bytearray((copy / shard).read_bytes())
  data[len(data) // 2] ^= 0xFF
  (copy / shard).write_bytes(bytes(data))
  with pytest.raises(DataError, match=shard):
    dataset.load_split(copy, dataset.manifest(copy)["shards"][0]["split"])
  (copy / shard).write_bytes(b"")
  with pytest.raises(DataError, match="cannot be read"):
    read_npz(copy / shard)


def test_a_split_left_in_its_mapped_shards_reads_as_the_loaded_one(tiny_dataset, tmp_path):
  loaded = dataset.load_split(tiny_dataset, "train")
  mapped = dataset.load_split(tiny_dataset, "train", mapped=True)
  depth = mapped["depth_mm"]
  assert isinstance(depth, dataset.MappedFrames) and isinstance(depth.parts[0], np.memmap)
  assert depth.shape == loaded["depth_mm"].shape and depth.dtype == np.uint16
  assert depth.nbytes == loaded["depth_mm"].nbytes
  for k in loaded:
    if k != "depth_mm":
      assert type(mapped[k]) is np.ndarray and np.array_equal(mapped[k], loaded[k]), k
  n = len(depth)
  depth = dataset.MappedFrames([depth.parts[0][:n // 3], depth.parts[0][n // 3:n // 2],
                                depth.parts[0][n // 2:]])   # as a split of three shards
  rng = np.random.default_rng(0)
  edges = depth.offsets[1:-1]                     # windows across a shard's first frame
  for idx in (rng.integers(0, n, (7, 3)), np.stack([edges - 1, edges, edges + 1], 1), [-1, 0],
              rng.random(n) < 0.3, slice(n - 5, n), slice(None, None, 7)):
    np.testing.assert_array_equal(depth[idx], loaded["depth_mm"][idx])
  np.testing.assert_array_equal(np.asarray(depth), loaded["depth_mm"])
  with pytest.raises(IndexError):
    depth[[n]]
  joined = dataset.concat_recordings([mapped, mapped], 100)
  np.testing.assert_array_equal(joined["depth_mm"][[n - 1, n]], loaded["depth_mm"][[-1, 0]])
  # what only np.load can read (a compressed member) and damage are named, not mapped wrong
  shard = tiny_dataset / dataset.manifest(tiny_dataset)["shards"][0]["file"]
  assert set(map_npz(shard)) == set(read_npz(shard))
  np.savez_compressed(tmp_path / "c.npz", a=np.arange(3))
  with pytest.raises(DataError, match="compressed"):
    map_npz(tmp_path / "c.npz")
  (tmp_path / "cut.npz").write_bytes(shard.read_bytes()[:1000])
  with pytest.raises(DataError, match="cut.npz' cannot be read"):
    map_npz(tmp_path / "cut.npz")
  with pytest.raises(DataError, match="damaged"):
    map_npz(shard, "0" * 64)


def test_shards_are_byte_deterministic_and_pickle_free(tmp_path):
  arrays = {"b": np.arange(5, dtype=np.int32), "a": np.ones((2, 3), np.uint16)}
  h1 = write_npz(tmp_path / "x.npz", arrays)
  h2 = write_npz(tmp_path / "y.npz", dict(reversed(list(arrays.items()))))
  assert h1 == h2 == sha256(tmp_path / "x.npz")
  with pytest.raises(TypeError, match="pickled"):
    write_npz(tmp_path / "z.npz", {"o": np.array([{}], dtype=object)})
  assert not (tmp_path / "z.npz").exists()


def test_stored_frames_match_mujoco_ray_caster(tiny_dataset):
  """Stored depth of episode 0 vs mj_multiRay on its exported MJCF, posed from the stored state."""
  from jaxnav.render import reference
  from jaxnav.sim.env import Env
  cfg = tiny_config()
  env = Env(cfg)
  m = mujoco.MjModel.from_xml_path(str(tiny_dataset / "scenes" / "episode_00000.xml"))
  d = mujoco.MjData(m)
  scene = episodes.scene_sampler(env, cfg.seed)(jnp.int32(0))
  frames = dataset.load_split(tiny_dataset, "train")
  for i in np.where(frames["episode"] == 0)[0][::5]:
    d.qpos[:3], d.qpos[3:7] = frames["pos"][i], frames["quat"][i]
    d.mocap_pos[env.bird_mocap] = frames["birds"][i]
    d.mocap_pos[env.victim_mocap] = np.asarray(scene.victims)[frames["victim_index"][i]]
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(frames["cam_pos"][i], d.cam_xpos[env.camera_id], atol=1e-4)
    ref = reference.multiray_depth(m, d, d.cam_xpos[env.camera_id], d.cam_xmat[env.camera_id].reshape(3, 3),
                                   Camera(env).spec, bodyexclude=env.drone_body)
    err = np.abs(frames["depth_mm"][i] / 1000.0 - ref)
    assert np.mean(err > 1.5e-3) <= 1e-3, (i, err.max())  # 1 mm + half a mm of quantisation
