"""Recorded depth folders from real sensors: EXR files, other cameras' views, depth units."""

import math
import warnings

import numpy as np
import OpenEXR
import pytest

from jaxnav.errors import FramesError
from jaxnav.infer import frames as jframes


def write_exr(path, channels, half=False):
  """A real OpenEXR file (ZIP-compressed scanlines) with the given (H, W) float channels."""
  dtype = np.float16 if half else np.float32
  header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
  OpenEXR.File(header, {k: np.asarray(v, dtype) for k, v in channels.items()}).write(str(path))


def _metres(seed, shape=(12, 16)):
  return np.random.default_rng(seed).uniform(0.3, 9.0, shape).astype(np.float32)


def _warned(fn, *args, **kw):
  """(fn's result, the messages of the warnings it gave)."""
  with warnings.catch_warnings(record=True) as rec:
    warnings.simplefilter("always")
    out = fn(*args, **kw)
  return out, [str(w.message) for w in rec]


def _quiet(fn, *args, **kw):
  with warnings.catch_warnings():
    warnings.simplefilter("error")        # any warning fails the call
    return fn(*args, **kw)


# ---------------------------------------------------------------- EXR (issue row 13)

def test_exr_depth_read_with_openexr(tmp_path):
  a, b, c, d = (_metres(k) for k in range(4))
  a[0, 0], a[0, 1], a[0, 2] = np.nan, np.inf, -1.0
  a[1, :] = 1e10                                            # Blender's "no hit" (sky)
  write_exr(tmp_path / "f0.exr", {"Z": a})                  # one FLOAT channel
  write_exr(tmp_path / "f1.exr", {"Y": b}, half=True)       # one HALF channel
  write_exr(tmp_path / "f2.exr", {"ViewLayer.Combined.R": d, "ViewLayer.Combined.G": d,
                                  "ViewLayer.Combined.B": d, "ViewLayer.Depth.Z": c})  # Blender
  write_exr(tmp_path / "f3.exr", {"R": d, "G": d, "B": d})   # grey depth saved as RGB
  out, files = _quiet(jframes.read_frames, tmp_path, 12, 16)
  assert [f.name for f in files] == ["f0.exr", "f1.exr", "f2.exr", "f3.exr"]
  mm = lambda m: np.clip(np.round(np.where(np.isfinite(m) & (m > 0), m, 0) * 1000), 0, 65535)
  want_a = mm(a.astype(np.float64))
  assert want_a[0, :3].tolist() == [0, 0, 0] and (want_a[1] == 65535).all()   # no return; far
  np.testing.assert_array_equal(out[0], want_a)            # both read as 1 by model.depth01
  np.testing.assert_array_equal(out[1], mm(b.astype(np.float16).astype(np.float64)))
  np.testing.assert_array_equal(out[2], mm(c.astype(np.float64)))
  np.testing.assert_array_equal(out[3], mm(d.astype(np.float64)))


@pytest.mark.parametrize("case", ["garbage", "ambiguous", "colour", "uint"])
def test_exr_files_that_hold_no_depth_are_refused_by_name(tmp_path, case):
  m = _metres(0)
  path = tmp_path / "bad.exr"
  if case == "garbage":
    path.write_bytes(b"not an exr file at all")
    match = "not a readable OpenEXR"
  elif case == "ambiguous":
    write_exr(path, {"left.Z": m, "right.Z": m})
    match = "cannot tell which one holds depth"
  elif case == "colour":
    write_exr(path, {"R": m, "G": m * 0.5, "B": m})
    match = "cannot tell which one holds depth"
  else:
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, {"Z": m.astype(np.uint32)}).write(str(path))
    match = "HALF or FLOAT"
  with pytest.raises(FramesError, match=match) as e:
    jframes.read_frames(tmp_path, 12, 16)
  assert str(path) in str(e.value)


# ---------------------------------------------------------------- other cameras (row 15)

def _directions(h, w, fx, fy, cx, cy):
  """Depth in mm that encodes each pixel's ray: 3000 + 1000 * tan_x, 3000 + 1000 * tan_y
  (OpenCV convention: pixel (0, 0)'s centre at 0, 0), as two frames of one recording."""
  tan_x = (np.arange(w) - cx) / fx
  tan_y = (np.arange(h) - cy) / fy
  x = np.broadcast_to(3000 + 1000 * tan_x, (h, w))
  y = np.broadcast_to((3000 + 1000 * tan_y)[:, None], (h, w))
  return np.round(x).astype(np.uint16), np.round(y).astype(np.uint16)


def _seen_tangents(out):
  return (out[0].astype(np.float64) - 3000) / 1000, (out[1].astype(np.float64) - 3000) / 1000


def _model_tangents(h, w, fovy_deg):
  """tan of each model pixel centre's ray (jaxnav.render.raycast: square pixels, centred)."""
  f = 0.5 * h / math.tan(math.radians(fovy_deg) / 2)
  return (np.arange(w) + 0.5 - w / 2) / f, (np.arange(h) + 0.5 - h / 2) / f


def _write_folder(folder, frames):
  folder.mkdir()
  for k, f in enumerate(frames):
    np.save(folder / f"{k}.npy", f)
  return folder


def test_another_aspect_ratio_is_centre_cropped_not_squashed(tmp_path):
  """256x192 (4:3) frames for a 64x64 model: the central 192x192, resized, with a warning."""
  x_mm, y_mm = _directions(192, 256, 200.0, 200.0, 127.5, 95.5)
  folder = _write_folder(tmp_path / "rec", [x_mm, y_mm])
  (out, _), said = _warned(jframes.read_frames, folder, 64, 64, model_fovy_deg=60.0)
  assert len(said) == 2 and "centre-cropped to the model's aspect ratio" in said[0]
  assert "the central 192x192 pixels" in said[0] and "field of view is unknown" in said[1]
  # every model pixel takes the source pixel under its centre, inside the central 192 columns
  cols = np.floor(32 + (np.arange(64) + 0.5) * 3).astype(int)
  np.testing.assert_array_equal(out[0, 0], x_mm[0, cols])
  np.testing.assert_array_equal(out[1, :, 0], y_mm[np.floor((np.arange(64) + 0.5) * 3).astype(int), 0])
  sx, sy = _seen_tangents(out)
  assert abs(sx[0, -1] / sy[-1, 0] - 1) < 0.05          # square view: no squash
  with pytest.raises(FramesError, match="--aspect=crop") as e:
    jframes.read_frames(folder, 64, 64, model_fovy_deg=60.0, aspect="refuse")
  assert str(folder / "0.npy") in str(e.value)
  # frames of the model's own size and shape: taken as they are, no warning
  same = _write_folder(tmp_path / "same", [x_mm[:64, :64]])
  np.testing.assert_array_equal(_quiet(jframes.read_frames, same, 64, 64, 60.0)[0][0],
                                x_mm[:64, :64])


@pytest.mark.parametrize("camera", ["fov", "intrinsics"])
def test_a_wider_camera_is_cropped_to_the_model_field_of_view(tmp_path, camera):
  """A 90 deg 4:3 camera (and one with non-square pixels and an off-centre principal point):
  each model pixel sees the direction the trained 60 deg camera's pixel would."""
  h, w = 240, 320
  if camera == "fov":
    fy = fx = 0.5 * h / math.tan(math.radians(90.0) / 2)
    cx, cy, kw = (w - 1) / 2, (h - 1) / 2, dict(fovy_deg=90.0)
  else:
    fx, fy, cx, cy = 130.0, 118.0, 171.3, 112.8
    kw = dict(intrinsics=(fx, fy, cx, cy))
  folder = _write_folder(tmp_path / "rec", _directions(h, w, fx, fy, cx, cy))
  with pytest.warns(UserWarning, match="wider than the model's"):
    out, _ = jframes.read_frames(folder, 32, 48, model_fovy_deg=60.0, **kw)
  want_x, want_y = _model_tangents(32, 48, 60.0)
  sx, sy = _seen_tangents(out)
  # within half a source pixel (plus the mm rounding) of the trained camera's ray
  np.testing.assert_allclose(sx[0], want_x, atol=0.5 / fx + 1e-3)
  np.testing.assert_allclose(sy[:, 0], want_y, atol=0.5 / fy + 1e-3)


def test_a_narrower_camera_is_warned_about(tmp_path):
  """A 45 deg camera for a 60 deg model: cropped to the model's aspect and scaled up (no
  invented border), with a warning that the model sees less than it was trained on."""
  h, w = 120, 160
  f = 0.5 * h / math.tan(math.radians(45.0) / 2)
  x_mm, y_mm = _directions(h, w, f, f, (w - 1) / 2, (h - 1) / 2)
  folder = _write_folder(tmp_path / "rec", [x_mm, y_mm])
  with pytest.warns(UserWarning, match="sees less than it was trained on"):
    out, _ = jframes.read_frames(folder, 32, 32, model_fovy_deg=60.0, fovy_deg=45.0)
  sx, sy = _seen_tangents(out)
  t = math.tan(math.radians(45.0) / 2)
  assert sy[0, 0] == pytest.approx(-t, abs=2 / f) and sy[-1, 0] == pytest.approx(t, abs=2 / f)
  assert sx[0, -1] == pytest.approx(t, abs=2 / f)        # the central square, all of its height


@pytest.mark.parametrize("bad,match", [
    (dict(fovy_deg=60.0, intrinsics=(100, 100, 50, 40)), "not both"),
    (dict(intrinsics=(600, 600, 639.5, 359.5)), "another resolution"),   # 1280x720's
    (dict(fovy_deg=190.0), "0, 180"),
    (dict(depth_unit="cm"), "--depth_unit")])
def test_impossible_camera_or_unit_is_refused(tmp_path, bad, match):
  folder = _write_folder(tmp_path / "rec", [np.full((80, 100), 2000, np.uint16)])
  with pytest.raises(FramesError, match=match):
    jframes.read_frames(folder, 32, 32, model_fovy_deg=60.0, **bad)


# ---------------------------------------------------------------- depth units (row 16)

def test_float_millimetres_are_warned_about_and_read_with_the_unit(tmp_path):
  mm = np.random.default_rng(0).uniform(400, 9000, (3, 12, 16)).astype(np.float32)
  folder = _write_folder(tmp_path / "mm", list(mm))
  write_exr(folder / "3.exr", {"Z": mm[0]})
  with pytest.warns(UserWarning, match="--depth_unit=mm") as rec:
    out, _ = jframes.read_frames(folder, 12, 16)
  message = str(rec[0].message)
  assert str(folder / "0.npy") in message and "3 more of 4 frames" in message
  assert (out == 65535).all()                    # what metres made of it: everything far
  out, _ = _quiet(jframes.read_frames, folder, 12, 16, depth_unit="mm")
  np.testing.assert_array_equal(out[:3], np.round(mm).astype(np.uint16))
  np.testing.assert_array_equal(out[3], np.round(mm[0]).astype(np.uint16))
  # metres given as mm: warned the other way
  with pytest.warns(UserWarning, match="--depth_unit=m "):
    jframes.read_frames(_write_folder(tmp_path / "m", [mm[0] / 1000]), 12, 16, depth_unit="mm")
  # metres of a mostly-sky Blender frame (1e10 = no hit) are metres: no warning
  sky = np.full((12, 16), 1e10, np.float32)
  sky[8:] = 3.5
  _quiet(jframes.read_frames, _write_folder(tmp_path / "sky", [sky]), 12, 16)
