"""Inference: streaming step == windowed model, frames folders, predict CLI, jax.export."""

import json
import math
import re
import subprocess
import sys

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import tiny_config
from jaxnav import models
from jaxnav.errors import CheckpointError, ExportError, FramesError
from jaxnav.infer import export as jexport
from jaxnav.infer import frames as jframes
from jaxnav.infer import predict
from jaxnav.sim.config import action_names
from jaxnav.models import streaming
from jaxnav.training import checkpoint
from jaxnav.training import state as tstate

T, H, W = 4, 32, 32


@pytest.fixture(scope="module")
def tiny_model():
  cfg = tiny_config()
  model = models.build_model(cfg.model)
  params = tstate.init_params(model, T, H, W, seed=0)
  return model, params


def _write_run(wd, params, victim_change=False):
  """wd as a workdir with a 'best' checkpoint of params, written with the Checkpointer."""
  cfg = tiny_config()
  cfg.train.seq_len, cfg.camera.height, cfg.camera.width = T, H, W
  cfg.model.victim_change = victim_change
  checkpoint.write_run_files(wd, cfg, action_names(cfg.sim))
  ck = checkpoint.Checkpointer(wd)
  ck.save_best(params, dict(step=1, epoch=1))
  ck.close()
  return wd


@pytest.fixture(scope="module")
def workdir(tmp_path_factory, tiny_model):
  """A workdir with a 'best' checkpoint of the tiny model."""
  return _write_run(tmp_path_factory.mktemp("run"), tiny_model[1])


def _window(frames, i):
  """The T-frame window ending at i, padded with frame 0: indices max(0, j)."""
  return frames[jnp.array([max(0, j) for j in range(i - T + 1, i + 1)])]


@pytest.fixture(scope="module")
def change_model():
  """The tiny model reading the victim vector's change as well (`model.victim_change`)."""
  cfg = tiny_config()
  cfg.model.victim_change = True
  model = models.build_model(cfg.model)
  return model, tstate.init_params(model, T, H, W, seed=0)


@pytest.fixture(scope="module")
def clearance_change_model():
  """The tiny model reading a ring's clearance in four headings and its change
  (`model.clearance_change`)."""
  cfg = tiny_config()
  cfg.model.ring, cfg.model.clearance_change = 4, True
  model = models.build_model(cfg.model)
  return model, tstate.init_params(model, T, H, W, seed=0)


@pytest.mark.parametrize("which", ["tiny_model", "change_model", "clearance_change_model"])
def test_stream_and_window_equal_recomputed_window(which, request):
  model, params = request.getfixturevalue(which)
  n, b = 7, 2
  frames = jax.random.uniform(jax.random.key(1), (n, b, H, W, 1))
  victims = jax.random.normal(jax.random.key(2), (n, b, 4)) * 5.0
  prev = jax.random.randint(jax.random.key(3), (n, b), -1, 9)
  clear = None
  if models.clearance_directions(model.spec):
    clear = jax.random.uniform(jax.random.key(4), (n, b, 4), maxval=5.0)
  for mode in streaming.MODES:
    step = streaming.make_step(model, mode)
    run = jax.jit(lambda s, f, v, p: streaming.run_sequence(step, params, s, f, v, p, None, clear))
    state = streaming.init_state(model, params, mode, T, H, W, batch=b)
    state, logits = run(state, frames, victims, prev)
    assert logits.shape == (n, b, 9)
    for i in range(n):
      ref = model.apply({"params": params}, jnp.swapaxes(_window(frames, i), 0, 1),
                        jnp.swapaxes(_window(victims, i), 0, 1), prev[i],
                        clearance=None if clear is None else jnp.swapaxes(_window(clear, i), 0, 1))
      np.testing.assert_allclose(logits[i], ref, atol=1e-5, err_msg=f"{mode} frame {i}")
    assert int(state.count[0]) == n
    # without given actions the stream flies its own argmax: frame i sees argmax(logits[i-1])
    state = streaming.init_state(model, params, mode, T, H, W, batch=b)
    _, fed = run(state, frames, victims, None)
    own = jnp.concatenate([jnp.full((1, b), -1), jnp.argmax(fed[:-1], -1)])
    _, again = run(streaming.init_state(model, params, mode, T, H, W, batch=b), frames, victims,
                   own.astype(jnp.int32))
    np.testing.assert_allclose(fed, again, atol=1e-5, err_msg=mode)


def test_pad_with_first_frame_and_reset(tiny_model):
  model, params = tiny_model
  step = jax.jit(streaming.make_step(model, "stream"))
  f0 = jax.random.uniform(jax.random.key(3), (H, W, 1))
  f1 = jax.random.uniform(jax.random.key(4), (H, W, 1))
  v = jnp.array([1.0, 2.0, 0.5, 2.3])
  state = streaming.init_state(model, params, "stream", T, H, W, batch=1)
  state, out0 = step(params, state, f0, v)            # unbatched frame, batch-1 state
  assert out0.shape == (9,) and bool(streaming.is_padded(state)[0])
  ref0 = model.apply({"params": params}, jnp.broadcast_to(f0, (1, T, H, W, 1)), v[None])[0]
  np.testing.assert_allclose(out0, ref0, atol=1e-5)
  state, out1 = step(params, state, f1, v)
  ref1 = model.apply({"params": params}, jnp.stack([f0] * (T - 1) + [f1])[None], v[None])[0]
  np.testing.assert_allclose(out1, ref1, atol=1e-5)
  state = streaming.reset(state, jnp.array([True]))
  state, out = step(params, state, f1, v)             # restart: f1 fills the whole window
  ref = model.apply({"params": params}, jnp.broadcast_to(f1, (1, T, H, W, 1)), v[None])[0]
  np.testing.assert_allclose(out, ref, atol=1e-5)


# ---------------------------------------------------------------- frames folders

def _depth_mm(seed, shape=(16, 20)):
  return np.random.default_rng(seed).integers(0, 9000, shape).astype(np.uint16)


def test_frames_reader_formats_order_and_nearest_resize(tmp_path):
  a, b, c = _depth_mm(0), _depth_mm(1), _depth_mm(2)
  cv2.imwrite(str(tmp_path / "f10.png"), c)
  cv2.imwrite(str(tmp_path / "f2.png"), b)
  np.save(tmp_path / "f1.npy", a)
  (tmp_path / "notes.txt").write_text("skipped")
  out, files = jframes.read_frames(tmp_path, 16, 20)
  assert [f.name for f in files] == ["f1.npy", "f2.png", "f10.png"]   # natural order
  np.testing.assert_array_equal(out, np.stack([a, b, c]))

  d = tmp_path / "float"
  d.mkdir()
  m = a.astype(np.float32) / 1000.0
  m[0, 0], m[0, 1], m[0, 2] = np.nan, np.inf, -1.0
  cv2.imwrite(str(d / "0.tiff"), m)
  np.save(d / "1.npy", m)
  out, _ = jframes.read_frames(d, 32, 40)                             # 2x nearest upsample
  want = a.copy()
  want[0, :3] = 0
  for k in range(2):
    np.testing.assert_array_equal(out[k][::2, ::2], want)
    assert set(np.unique(out[k])) <= set(np.unique(want))             # no blended depths


@pytest.mark.parametrize("case", ["mixed", "rgb", "8bit", "empty", "other", "victims"])
def test_frames_reader_refuses_bad_input(tmp_path, case):
  cv2.imwrite(str(tmp_path / "a.png"), _depth_mm(0))
  bad = {"mixed": "b.png", "rgb": "b.png", "8bit": "b.png", "other": "b.jpg",
         "empty": None, "victims": "victims.csv"}[case]
  if case == "mixed":
    cv2.imwrite(str(tmp_path / bad), _depth_mm(1, (8, 8)))
  elif case == "rgb":
    cv2.imwrite(str(tmp_path / bad), np.zeros((16, 20, 3), np.uint16))
  elif case == "8bit":
    cv2.imwrite(str(tmp_path / bad), np.zeros((16, 20), np.uint8))
  elif case == "other":
    cv2.imwrite(str(tmp_path / bad), np.zeros((16, 20), np.uint8))
  elif case == "empty":
    (tmp_path / "a.png").unlink()
    bad = tmp_path.name
  with pytest.raises(FramesError, match=bad):
    if case == "victims":
      (tmp_path / bad).write_text("frame,dx,dy,dz,d\n0,1,2,3,4\n1,1,2,3,4\n")
      jframes.read_victims(tmp_path / bad, 1)
    else:
      jframes.read_frames(tmp_path, 16, 20)


# ---------------------------------------------------------------- simulator folder + predict

@pytest.fixture(scope="module")
def sample_folder(tiny_dataset, tmp_path_factory):
  from jaxnav.data import dataset
  data = dataset.load_split(tiny_dataset, "test")
  ep = int(data["episode"][0])
  out = jframes.write_sample_folder(tiny_dataset, "test", ep, tmp_path_factory.mktemp("sample"))
  sel = np.flatnonzero(data["episode"] == ep)
  sel = sel[np.argsort(data["step"][sel], kind="stable")]
  return out, data["depth_mm"][sel], data["label"][sel]


def test_simulator_frames_round_trip_exactly(sample_folder):
  folder, depth, labels = sample_folder
  depth = depth.reshape(depth.shape[:3])
  out, files = jframes.read_frames(folder, *depth.shape[1:])
  assert len(files) == len(depth)
  np.testing.assert_array_equal(out, depth)
  np.testing.assert_array_equal(
      jframes.read_labels(folder / "labels.csv", len(depth), action_names(tiny_config().sim)),
      labels)
  assert jframes.read_victims(folder / "victims.csv", len(depth)).shape == (len(depth), 4)
  odo = jframes.read_odometry(folder / "odometry.csv", len(depth))
  assert odo.shape == (len(depth), 6) and np.abs(odo).max() > 0


def test_predict_asks_for_the_odometry_a_model_takes(tmp_path, sample_folder):
  cfg = tiny_config()
  cfg.model.odometry_embed_dim = 4
  cfg.train.seq_len, cfg.camera.height, cfg.camera.width = T, H, W
  model = models.build_model(cfg.model)
  checkpoint.write_run_files(tmp_path, cfg, action_names(cfg.sim))
  ck = checkpoint.Checkpointer(tmp_path)
  ck.save_best(tstate.init_params(model, T, H, W, seed=0), dict(step=1, epoch=1))
  ck.close()
  with pytest.raises(FramesError, match="--odometry"):
    predict.predict_folder(tmp_path, sample_folder[0], tmp_path / "pred")
  assert not (tmp_path / "pred").exists()                      # refused before any output


def test_predict_end_to_end(workdir, sample_folder, tmp_path):
  folder = sample_folder[0]
  out = tmp_path / "pred"
  predict.predict_folder(workdir, folder, out, victims_csv=folder / "victims.csv",
                         labels_csv=folder / "labels.csv")
  n = len(sample_folder[1])
  rows = (out / "predictions.csv").read_text().strip().splitlines()
  assert len(rows) == n + 1
  assert sum(r.split(",")[4] == "1" for r in rows[1:]) == T - 1        # padded flags
  assert len(list((out / "annotated").glob("*.png"))) == n
  for f in ("grid.png", "distribution.png", "metrics.json"):
    assert (out / f).is_file(), f
  m = json.loads((out / "metrics.json").read_text())
  assert 0.0 <= m["accuracy"] <= 1.0
  with pytest.raises(FileExistsError, match="not empty"):
    predict.predict_folder(workdir, folder, out)
  # with the flight log, frame i's previous action is the one flown after frame i-1
  flown = jframes.read_labels(folder / "actions.csv", n, action_names(tiny_config().sim))
  predict.predict_folder(workdir, folder, tmp_path / "pred2", victims_csv=folder / "victims.csv",
                         actions_csv=folder / "actions.csv")
  model, params = checkpoint.load_model(workdir)[:2]
  depth01 = models.normalize_depth(jframes.read_frames(folder, H, W)[0], 8.0)   # camera range
  victims = jframes.read_victims(folder / "victims.csv", n)
  want = predict.predict_frames(model, params, T, depth01, victims, flown)
  rows = (tmp_path / "pred2" / "predictions.csv").read_text().strip().splitlines()[1:]
  got = np.array([[float(x) for x in r.split(",")[-9:]] for r in rows])
  np.testing.assert_allclose(got, np.asarray(jax.nn.softmax(want, -1)), atol=1e-4)


def test_predict_replaces_its_outputs_whole_and_never_its_inputs(workdir, sample_folder, tmp_path,
                                                                 monkeypatch):
  folder, out = sample_folder[0], tmp_path / "pred"
  run = lambda out, **kw: predict.predict_folder(workdir, folder, out,
                                                victims_csv=folder / "victims.csv", **kw)
  run(out)
  before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
  written = []

  def killed_on_the_third(path, img):
    written.append(path)
    if len(written) == 3:
      raise KeyboardInterrupt("killed")
  monkeypatch.setattr(jframes, "write_png", killed_on_the_third)
  with pytest.raises(KeyboardInterrupt):
    run(out, overwrite=True)
  assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
  assert sorted(p.name for p in tmp_path.iterdir()) == ["pred"]     # no partial folder left
  monkeypatch.undo()
  frames = sorted(p.name for p in folder.iterdir())
  for bad in (folder, folder.parent):       # --overwrite would delete the frames themselves
    with pytest.raises(FileExistsError, match="holds the input"):
      run(bad, overwrite=True)
  assert sorted(p.name for p in folder.iterdir()) == frames
  (tmp_path / "notes.txt").write_text("mine")          # a file is never replaced by a folder
  with pytest.raises(FileExistsError, match="is a file"):
    run(tmp_path / "notes.txt", overwrite=True)
  assert (tmp_path / "notes.txt").read_text() == "mine"


def _as_recorded_by_a_wider_camera(folder, out):
  """The simulator's 32x32 frames (fovy 60) as a 160x120 (4:3) float EXR recording in
  millimetres of a wider camera: 3x upsampled, inside a border of near obstacles (600 mm) the
  model's camera never saw. Returns the recording and its vertical field of view."""
  from test_frames import write_exr
  out.mkdir()
  for p in jframes.list_frames(folder):
    big = np.full((120, 160), 600.0, np.float32)
    big[12:108, 32:128] = np.kron(jframes.read_depth_mm(p), np.ones((3, 3))).astype(np.float32)
    write_exr(out / f"{p.stem}.exr", {"Z": big})
  return out, math.degrees(2 * math.atan(120 / 96 * math.tan(math.radians(30.0))))


@pytest.mark.slow
def test_predict_on_another_camera_recording_equals_the_model_camera(workdir, sample_folder,
                                                                     tmp_path):
  """A 4:3 EXR recording in mm with a wider field of view, given --fov and --depth_unit=mm,
  is cropped to the model's camera: the same predictions as on the simulator's own frames;
  through the command line too."""
  folder = sample_folder[0]
  rec, fov = _as_recorded_by_a_wider_camera(folder, tmp_path / "rec")
  victims = folder / "victims.csv"
  with pytest.warns(UserWarning, match="wider than the model's"):
    predict.predict_folder(workdir, rec, tmp_path / "pred", victims_csv=victims, fovy_deg=fov,
                           depth_unit="mm")
  n = len(sample_folder[1])
  model, params = checkpoint.load_model(workdir)[:2]
  want = predict.predict_frames(model, params, T, model.depth01(jframes.read_frames(folder, H, W)[0]),
                                jframes.read_victims(victims, n))
  rows = (tmp_path / "pred" / "predictions.csv").read_text().strip().splitlines()[1:]
  got = np.array([[float(x) for x in r.split(",")[5:]] for r in rows])
  np.testing.assert_allclose(got, np.asarray(jax.nn.softmax(want, -1)), atol=1e-4)

  r = subprocess.run([sys.executable, "-m", "jaxnav.predict", f"--workdir={workdir}",
                      f"--frames={rec}", f"--victims={victims}", f"--out={tmp_path / 'cli'}",
                      f"--fov={fov!r}", "--depth_unit=mm"], capture_output=True, text=True,
                     cwd=tmp_path)
  assert r.returncode == 0, r.stderr
  assert "wider than the model's" in r.stderr
  assert (tmp_path / "cli" / "predictions.csv").read_text() == (
      tmp_path / "pred" / "predictions.csv").read_text()


# ---------------------------------------------------------------- export

_CHILD = r"""
import sys
jax_only, flatbuffers = sys.argv[2], sys.argv[3]   # site folders: jax and what it needs; flatbuffers
sys.path.append(jax_only)
import json, numpy as np, jax
d = sys.argv[1]
read = lambda name: bytearray(open(d + '/' + name, 'rb').read())
try:                                     # the export needs flatbuffers, as export.json says
  jax.export.deserialize(read('window.jaxexport'))
  raise AssertionError('deserialised without flatbuffers')
except ImportError as e:
  assert 'flatbuffers' in str(e), e
sys.path.append(flatbuffers)
s = jax.export.deserialize(read('stream_step.jaxexport'))
w = jax.export.deserialize(read('window.jaxexport'))
assert set(s.platforms) == set(w.platforms) == {'cpu', 'cuda'}, (s.platforms, w.platforms)
meta = json.load(open(d + '/export.json'))
x = np.load(d + '/inputs.npz')
buf = np.zeros(meta['stream_inputs']['buffer'], np.float32); cnt = np.zeros((1,), np.int32)
vic = np.zeros(meta['stream_inputs']['victims'], np.float32)
outs = []
for i in range(x['frames'].shape[0]):
  buf, vic, cnt, lg = s.call(buf, vic, cnt, x['frames'][i], x['victim'][i], x['prev'], x['odo'])
  outs.append(np.asarray(lg))
np.savez(d + '/child.npz', stream=np.stack(outs),
         window=np.asarray(w.call(x['window'], x['victims'], x['prev'], x['odo'])))
assert 'flatbuffers' in sys.modules
try:
  import jaxnav
  raise AssertionError('jaxnav importable')
except ImportError:
  pass
"""


def _site_of(folder, names, follow=True):
  """folder as a site-packages holding only the installed distributions `names` (with what
  they require, if follow), as links: a venv with nothing else."""
  from importlib import metadata
  folder.mkdir()
  todo, done = list(names), set()
  while todo:
    dist = metadata.distribution(todo.pop())
    if dist.metadata["Name"].lower() in done:
      continue
    done.add(dist.metadata["Name"].lower())
    if follow:
      todo += [re.match(r"[A-Za-z0-9_.-]+", r).group() for r in dist.requires or () if ";" not in r]
    assert dist.files is not None, f"{dist.metadata['Name']} was installed without a RECORD"
    for top in {f.parts[0] for f in dist.files} - {".."}:
      if not (folder / top).exists():
        (folder / top).symlink_to(dist.locate_file(top))
  return folder


@pytest.mark.slow
def test_export_runs_without_jaxnav(change_model, tmp_path):
  """The export loads and runs, on CPU and CUDA platforms, in a process that can import only
  jax, numpy and flatbuffers (and fails without flatbuffers, as its docs say)."""
  # the model that reads the victim vector's change: the exported stream must carry the
  # vectors of the window (the vector moves here, so a stream without them would differ)
  model, params = change_model
  out = jexport.export_workdir(_write_run(tmp_path / "run", params, victim_change=True),
                               tmp_path / "exp")
  frames = np.asarray(jax.random.uniform(jax.random.key(5), (6, 1, H, W, 1)))
  depth_mm = (frames[..., 0] * 1000.0 * model.spec.depth_max_m).astype(np.float32)  # raw input
  victim = np.array([[1.0, -2.0, 0.3, 2.3]], np.float32)
  victims = victim + np.arange(6, dtype=np.float32)[:, None, None] * np.float32([0.3, 0.1, 0, -0.2])
  window = frames[-T:, 0][None]
  window_mm = depth_mm[-T:, 0][None]
  prev = np.array([4], np.int32)
  odo = np.array([[1.5, 0.2, 0.0, 0.0, 0.0, 0.3]], np.float32)
  np.savez(out / "inputs.npz", frames=depth_mm, victim=victims, window=window_mm,
           victims=np.swapaxes(victims[-T:], 0, 1), prev=prev, odo=odo)
  # -I -S: no site-packages, no PYTHONPATH; the child adds one folder of jax, then flatbuffers
  sites = [_site_of(tmp_path / "jax_only", ["jax", "numpy"]),
           _site_of(tmp_path / "flatbuffers", ["flatbuffers"], follow=False)]
  r = subprocess.run([sys.executable, "-I", "-S", "-c", _CHILD, str(out), *map(str, sites)],
                     cwd=tmp_path, capture_output=True, text=True)
  assert r.returncode == 0, r.stderr
  child = np.load(out / "child.npz")
  step = jax.jit(streaming.make_step(model, "stream"))
  state = streaming.init_state(model, params, "stream", T, H, W, batch=1)
  for i in range(len(frames)):
    state, lg = step(params, state, frames[i], victims[i], prev)
    np.testing.assert_allclose(child["stream"][i], lg, atol=1e-5)
  np.testing.assert_allclose(child["window"], model.apply(
      {"params": params}, window, np.swapaxes(victims[-T:], 0, 1), prev), atol=1e-5)
  np.testing.assert_allclose(child["window"], child["stream"][-1], atol=1e-5)
  meta = json.loads((out / "export.json").read_text())
  assert meta["action_names"][0] and meta["inputs"]["uses_odometry"] is False
  assert meta["rules_prior"] == 0.0                  # trained alone: flies its own argmax
  assert meta["inputs"]["uses_victim_change"] is True and meta["format"] == jexport.EXPORT_FORMAT
  assert meta["model"]["depth_max_m"] == model.spec.depth_max_m and "millimetres" in meta["inputs"]["depth_mm"]
  assert set(meta["platforms"]) == {"cpu", "cuda"} and "jax, numpy and flatbuffers" in meta["runtime"]
  assert not np.allclose(child["stream"][-1], model.apply(      # the change is read
      {"params": params}, window, np.repeat(victims[-1:], T, 0).swapaxes(0, 1), prev), atol=1e-4)

  (out / jexport.WINDOW_FILE).write_bytes(b"garbage")
  with pytest.raises(ExportError, match="not a valid"):
    jexport.load_exported(out)
  with pytest.raises(ExportError, match="missing"):
    jexport.load_exported(tmp_path / "nowhere")
  with pytest.raises(CheckpointError):
    jexport.export_workdir(tmp_path / "no_run", tmp_path / "exp2")


# ---------------------------------------------------------------- closed loop

@pytest.fixture(scope="module")
def odometry_workdir(tmp_path_factory):
  """A workdir whose (random) model also takes the drone's odometry."""
  cfg = tiny_config()
  cfg.model.odometry_embed_dim = 4
  cfg.train.seq_len, cfg.camera.height, cfg.camera.width = T, H, W
  model = models.build_model(cfg.model)
  # random weights N(0, 0.3^2) everywhere (biases too), so the argmax follows the inputs
  rng = np.random.default_rng(3)
  params = jax.tree_util.tree_map(lambda x: jnp.asarray(0.3 * rng.normal(size=x.shape), x.dtype),
                                  tstate.init_params(model, T, H, W, seed=3))
  wd = tmp_path_factory.mktemp("odometry_run")
  checkpoint.write_run_files(wd, cfg, action_names(cfg.sim))
  ck = checkpoint.Checkpointer(wd)
  ck.save_best(params, dict(step=1, epoch=1))
  ck.close()
  return wd, cfg, model, params


def test_a_flight_with_other_settings_writes_its_own_report():
  """DIR/fly/<name>: the split for the run's own flights; fewer episodes, another rules prior,
  the veto or a sensor each add to the name, so no flight replaces another's report."""
  from jaxnav.data.episodes import episode_ids
  from jaxnav.rollout.closed_loop import report_name
  cfg = tiny_config()
  cfg.dagger.rules_prior = 4.0
  val, unseen = episode_ids(cfg, "val"), episode_ids(cfg, "unseen")
  assert report_name(cfg, "val", val, 4.0, False, "none") == "val"
  assert report_name(cfg, "unseen", unseen, 4.0, False, None) == "unseen"
  assert report_name(cfg, "unseen", episode_ids(cfg, "unseen", 1000), 4.0, False, None) == "unseen-1000ep"
  assert report_name(cfg, "val", val[:1], 1.0, True, "tof") == "val-1ep-w1-veto-tof"
  assert report_name(cfg, "val", val, 0.0, False, "stereo") == "val-w0-stereo"
  cfg.dagger.veto = True                       # a run that flies with the veto
  assert report_name(cfg, "val", val, 4.0, True, None) == "val"
  assert report_name(cfg, "val", val, 4.0, False, None) == "val-noveto"


@pytest.mark.slow
def test_fly_flies_what_the_model_predicts_on_its_own_frames(odometry_workdir):
  """Closed loop: every action flown is the argmax of the model on the frames, victim vectors
  and odometry that flight produced, given its own previous action; the expert flies the
  same episodes."""
  from jaxnav.data import dataset, recorder
  from jaxnav.render.camera import Camera
  from jaxnav.rollout import closed_loop
  from jaxnav.sim.env import Env

  wd, cfg, model, params = odometry_workdir
  report = closed_loop.fly(wd, "val", progress=False)
  ids = report["episode_ids"]
  assert [r["pilot"] for r in report["rows"]] == ["model", "rules", "expert"]
  assert all(r["episodes"] == len(ids) for r in report["rows"])
  assert (wd / "fly" / "val.png").is_file()
  written = json.loads((wd / "fly" / "val.json").read_text())
  assert written["rows"] == report["rows"] and written["episode_ids"] == ids
  for row in written["rows"]:                        # the failures name the episodes of the rates
    named = written["failures"][row["pilot"]]
    for kind, episodes in named.items():
      assert set(episodes) <= set(ids) and len(episodes) == round(row[kind] * len(ids))
    crashes = written["crash_actions"][row["pilot"]]   # by the action flown into them
    assert sum(crashes.values()) == round(row["scenery_collision"] * len(ids))

  flown = report["flights"]["model"]["action"][0]                   # (steps,)
  env = Env(cfg)
  frames = recorder.replay(env, Camera(env), cfg.seed, ids[0], jnp.asarray(flown))
  depth01 = model.depth01(frames["depth_mm"])
  prev = np.concatenate([[-1], flown[:-1]]).astype(np.int32)
  odometry = dataset.odometry({k: np.asarray(frames[k]) for k in ("quat", "vel", "ang_vel")})
  logits = streaming.stream_logits(model, params, T, depth01[:, None], frames["victim"][:, None],
                                   prev[:, None], odometry[:, None])[:, 0]
  np.testing.assert_array_equal(np.asarray(jnp.argmax(logits, -1)), flown)
  assert len(set(flown.tolist())) > 1                    # the check sees the model decide
  # the same episodes flown one at a time (`worlds`, e.g. a GPU's thousand at once): the same
  # flights, the rules' and the expert's read from the dataset's flight cache
  alone = closed_loop.fly(wd, "val", progress=False, worlds=1)
  assert alone["worlds"] == 1 and report["worlds"] == min(cfg.data.worlds_per_batch, len(ids)) > 1
  for key, value in report["flights"]["model"].items():
    np.testing.assert_array_equal(alone["flights"]["model"][key], value, err_msg=key)
  assert alone["rows"] == report["rows"]


def test_unseen_scenes_are_in_no_split():
  from jaxnav.data.episodes import UNSEEN_BASE, UNSEEN_EPISODES, episode_ids, split_of_episodes
  cfg = tiny_config()
  ids = episode_ids(cfg, "unseen", 5)
  assert ids.tolist() == list(range(UNSEEN_BASE, UNSEEN_BASE + 5))
  bigger = tiny_config()
  bigger.data.num_episodes = 600               # the same unseen scenes whatever the dataset size
  assert episode_ids(bigger, "unseen", 5).tolist() == ids.tolist()
  splits = split_of_episodes(cfg.data.num_episodes, cfg.data.split_fractions)
  assert not set(ids.tolist()) & {e for r in splits.values() for e in r}
  assert episode_ids(cfg, "unseen").size == UNSEEN_EPISODES
  assert episode_ids(cfg, "val", 1).tolist() == [splits["val"][0]]
