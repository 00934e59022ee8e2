"""Folders of depth frames for `predict`: read, validate, crop to the model's view, resize; and
export a simulator episode.

A frames folder holds one file per frame, taken in natural order (frame2 < frame10):
  *.png            16-bit single-channel, millimetres, 0 = no return
  *.exr            float (HALF or FLOAT) z-depth, read with the OpenEXR package: the file's one
                   channel, else the one named Z or *depth* (Blender's `ViewLayer.Depth.Z`),
                   else R of an RGB image whose channels are equal
  *.tif(f)         32-bit float single-channel (read with cv2.IMREAD_UNCHANGED)
  *.npy            (H, W) or (H, W, 1): uint16 millimetres, or float
Float files hold metres unless told `depth_unit="mm"` (`--depth_unit=mm`); integer files are
millimetres. A folder whose float frames have a median depth beyond 100 m (or, read as mm,
below 5 cm) gets a warning naming the file: millimetres read as metres make every pixel far.
NaN, inf and negative depths count as no return (0).

Frames become the model's input as its camera would have seen them: a square-pixel pinhole of
the trained `camera.fovy_deg`, centred. Without the recorded camera's field of view, frames
of another aspect ratio are centre-cropped to the model's (a warning says so; `aspect="refuse"`
refuses them instead), never squashed. With it (`fovy_deg`, vertical, or OpenCV/RealSense
`intrinsics` fx, fy, cx, cy in pixels of the recorded frames), a wider view is cropped to the
model's field of view around the principal point; a narrower one is cropped to the model's
aspect ratio and scaled up, with a warning that the model sees less than it was trained on.
Each model pixel then takes the recorded pixel under its centre (nearest neighbour):
averaging across a depth edge would invent surfaces halfway between foreground and background.

Files named *.csv, *.json, *.txt, *.md and hidden files are skipped (side files such as
victims.csv); any other file is refused, as are mixed sizes, 3-channel and 8-bit images, and an
empty folder. Errors name the file.

Side files (optional): victims.csv, one row per frame, `frame,dx_m,dy_m,dz_m,dist_m` (heading
frame, metres; the frame column and header are optional); labels.csv, `frame,label[,action]`
(label id, or action name in the last column).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import pathlib
import re
import warnings

import cv2
import numpy as np

from jaxnav.errors import FramesError

IMAGE_EXTS = (".png", ".exr", ".tif", ".tiff", ".npy")
SKIP_EXTS = (".csv", ".json", ".txt", ".md")
MAX_MM = 65535
DEPTH_UNITS = {"m": 1000.0, "mm": 1.0}        # millimetres per unit of a float file
ASPECTS = ("crop", "refuse")
FAR_MEDIAN_M = 100.0      # a float frame whose valid pixels' median lies beyond: mm read as m
NEAR_MEDIAN_M = 0.05      # ... or nearer than this: metres read as mm
NO_HIT = 1e6              # float depths from here on are "no hit" markers (Blender writes 1e10)
TOLERANCE = 0.01          # fields of view and aspect ratios within 1% count as equal


def write_png(path: pathlib.Path, img: np.ndarray) -> None:
  """Writes an 8- or 16-bit image as PNG; raises where cv2.imwrite would return False."""
  ok, buf = cv2.imencode(".png", img)
  if not ok:
    raise FramesError(f"could not encode '{path}' as PNG ({img.dtype}, shape {img.shape})")
  pathlib.Path(path).write_bytes(buf.tobytes())


def natural_key(name: str):
  return [int(s) if s.isdigit() else s.lower() for s in re.split(r"(\d+)", name)]


def list_frames(folder) -> list[pathlib.Path]:
  folder = pathlib.Path(folder)
  if not folder.is_dir():
    raise FramesError(f"frames folder '{folder}' does not exist")
  files = []
  for p in sorted(folder.iterdir(), key=lambda p: natural_key(p.name)):
    if p.name.startswith(".") or p.is_dir() or p.suffix.lower() in SKIP_EXTS:
      continue
    if p.suffix.lower() not in IMAGE_EXTS:
      raise FramesError(f"'{p}' is not a depth frame (expected one of {IMAGE_EXTS}); move it "
                        f"out of the frames folder")
    files.append(p)
  if not files:
    raise FramesError(f"frames folder '{folder}' holds no depth frames ({IMAGE_EXTS})")
  return files


def read_exr(path) -> np.ndarray:
  """The depth channel of an OpenEXR file (any part) as stored, e.g. (H, W) float32."""
  try:
    import OpenEXR  # pylint: disable=import-outside-toplevel
  except ImportError as e:
    raise FramesError(f"'{path}': EXR frames need the OpenEXR package, a jaxnav dependency: "
                      f"pip install -e . (or pip install OpenEXR)") from e
  try:
    with OpenEXR.File(str(path), separate_channels=True) as f:
      multi = len(f.parts) > 1
      channels = {(f"{part.name()}." if multi else "") + name: ch.pixels
                  for part in f.parts for name, ch in part.channels.items()}
      name = _depth_channel(path, channels)
      arr = np.array(channels[name])
  except FramesError:
    raise
  except Exception as e:  # noqa: BLE001 - OpenEXR raises RuntimeError for any unreadable file
    raise FramesError(f"'{path}' is not a readable OpenEXR file ({e})") from e
  if arr.dtype == object:
    raise FramesError(f"'{path}' is a deep EXR image: depth frames must be flat (one sample "
                      f"per pixel)")
  if not np.issubdtype(arr.dtype, np.floating):
    raise FramesError(f"'{path}': EXR channel '{name}' holds {arr.dtype}; depth must be a HALF "
                      f"or FLOAT channel (a UINT channel is an id mask, not depth)")
  return arr


def _depth_channel(path, channels: dict) -> str:
  names = sorted(channels)
  if len(names) == 1:
    return names[0]
  depth = [n for n in names if n.split(".")[-1] == "Z" or "depth" in n.lower()]
  if len(depth) == 1:
    return depth[0]
  if not depth and {"R", "G", "B"} <= set(names) and all(
      np.array_equal(channels["R"], channels[c], equal_nan=True) for c in "GB"):
    return "R"                                         # grey depth saved as RGB
  raise FramesError(f"'{path}' has EXR channels {names}: cannot tell which one holds depth; "
                    f"write depth as the file's only channel, or name it Z")


def read_depth(path) -> np.ndarray:
  """One frame as stored: (H, W) integer millimetres or float (metres unless told mm)."""
  path = pathlib.Path(path)
  if path.suffix.lower() == ".npy":
    try:
      arr = np.load(path, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - any unreadable file gets the same message
      raise FramesError(f"'{path}' is not a readable .npy array ({e})") from e
  elif path.suffix.lower() == ".exr":
    arr = read_exr(path)
  else:
    arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if arr is None:
      raise FramesError(f"'{path}' could not be decoded as an image")
  if arr.ndim == 3 and arr.shape[2] == 1:
    arr = arr[..., 0]
  if arr.ndim != 2:
    raise FramesError(f"'{path}' has shape {arr.shape}: expected one depth channel (H, W); "
                      f"colour images are not depth")
  if arr.dtype in (np.uint8, np.int8):
    raise FramesError(f"'{path}' is an 8-bit image: depth must be 16-bit millimetres or float "
                      f"metres (an 8-bit visualisation has lost the range)")
  if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
    raise FramesError(f"'{path}' has dtype {arr.dtype}: expected uint16 mm or float metres")
  return arr


def _mm_per_unit(depth_unit: str) -> float:
  if depth_unit not in DEPTH_UNITS:
    raise FramesError(f"depth unit '{depth_unit}' unknown: float frames hold one of "
                      f"{sorted(DEPTH_UNITS)} (--depth_unit)")
  return DEPTH_UNITS[depth_unit]


def to_mm(arr: np.ndarray, depth_unit: str = "m") -> np.ndarray:
  """A frame as stored -> (H, W) uint16 millimetres, 0 = no return."""
  if arr.dtype == np.uint16:
    return arr
  if np.issubdtype(arr.dtype, np.floating):
    m = arr.astype(np.float64)
    m = np.where(np.isfinite(m) & (m > 0), m, 0.0)
    return np.clip(np.round(m * _mm_per_unit(depth_unit)), 0, MAX_MM).astype(np.uint16)
  return np.clip(arr, 0, MAX_MM).astype(np.uint16)          # e.g. int32 millimetres


def read_depth_mm(path, depth_unit: str = "m") -> np.ndarray:
  """One frame as (H, W) uint16 millimetres, 0 = no return; float files in `depth_unit`."""
  return to_mm(read_depth(path), depth_unit)


def median_depth_m(arr: np.ndarray, depth_unit: str = "m") -> float | None:
  """The median of a frame's valid depths in metres (None when it has none)."""
  per_m = (_mm_per_unit(depth_unit) if np.issubdtype(arr.dtype, np.floating) else 1.0) / 1000.0
  v = arr[::2, ::2].astype(np.float64)
  v = v[np.isfinite(v) & (v > 0) & (v < NO_HIT)]
  return float(np.median(v)) * per_m if v.size else None


def check_depth_unit(medians: list, floats: list, files: list, depth_unit: str = "m") -> None:
  """Warns, naming the first file, when frames' median depths (metres, None: no valid pixel)
  look like the wrong unit; floats[i]: whether file i holds floats (which depth_unit reads)."""
  def warn(bad, what, fix):
    i = bad[0]
    more = f" (and {len(bad) - 1} more of {len(files)} frames)" if len(bad) > 1 else ""
    unit = f"float read as {depth_unit}" if floats[i] else "integer read as mm"
    warnings.warn(f"'{files[i]}'{more}: the median depth of its valid pixels is "
                  f"{medians[i]:.4g} m ({unit}), {what}; {fix}", stacklevel=4)
  far = [i for i, m in enumerate(medians) if m is not None and m > FAR_MEDIAN_M]
  near = [i for i, m in enumerate(medians) if m is not None and m < NEAR_MEDIAN_M]
  if far:
    warn(far, "beyond any depth camera's range: the values look like millimetres",
         "pass --depth_unit=mm (float files are read as metres unless told)"
         if depth_unit == "m" else "check the recording's unit")
  if near:
    i = near[0]
    warn(near, "nearer than any depth camera sees: the values look like metres",
         "pass --depth_unit=m (the default) if the float files hold metres"
         if floats[i] and depth_unit == "mm" else
         "integer frames must hold millimetres (a float file may hold metres)"
         if not floats[i] else "check the recording's unit")


@dataclasses.dataclass(frozen=True)
class View:
  """The window of a recorded frame that the model's image covers: centre and size, in pixels
  of the recorded frame (corner convention: pixel (0, 0) spans [0, 1) x [0, 1))."""
  cx: float
  cy: float
  width: float
  height: float


def model_view(src_h: int, src_w: int, height: int, width: int, model_fovy_deg: float | None,
               fovy_deg: float | None = None, intrinsics=None,
               aspect: str = "crop") -> tuple[View, list[str]]:
  """Where the model's (height, width) image lies in a (src_h, src_w) recorded frame, and the
  warnings that says. The model's camera: square pixels, vertical fov model_fovy_deg, centred.

  fovy_deg: the recorded camera's vertical field of view (square pixels, centred). intrinsics:
  its (fx, fy, cx, cy) in pixels, OpenCV/RealSense convention (pixel (0, 0)'s centre at 0, 0).
  Neither: the field of view is unknown, frames are centre-cropped to the model's aspect.
  aspect="refuse": FramesError for frames whose aspect ratio differs from the model's.
  """
  if aspect not in ASPECTS:
    raise FramesError(f"aspect '{aspect}' unknown: one of {ASPECTS} (--aspect)")
  if fovy_deg is not None and intrinsics is not None:
    raise FramesError("give the recorded camera's field of view once: --fov or --intrinsics, "
                      "not both")
  size = f"{src_w}x{src_h}"
  if intrinsics is not None:
    if len(intrinsics) != 4:
      raise FramesError(f"intrinsics {intrinsics}: expected fx, fy, cx, cy (pixels)")
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    if not (fx > 0 and fy > 0 and 0 <= cx <= src_w - 1 and 0 <= cy <= src_h - 1):
      raise FramesError(f"intrinsics fx={fx:g} fy={fy:g} cx={cx:g} cy={cy:g} do not fit {size} "
                        f"frames (focal lengths > 0, principal point inside): are they the "
                        f"intrinsics of another resolution?")
    cx, cy = cx + 0.5, cy + 0.5                                  # to the corner convention
  elif fovy_deg is not None:
    if not 0 < fovy_deg < 180:
      raise FramesError(f"--fov={fovy_deg:g}: the recorded camera's vertical field of view "
                        f"must lie in (0, 180) degrees")
    fy = fx = 0.5 * src_h / math.tan(math.radians(fovy_deg) / 2)
    cx, cy = 0.5 * src_w, 0.5 * src_h
  else:
    fx = fy = None
    cx, cy = 0.5 * src_w, 0.5 * src_h
  # aspect ratios of the views (in angle: tan x / tan y), recorded and model
  src_aspect = (src_w / fx) / (src_h / fy) if fx else src_w / src_h
  if abs(src_aspect / (width / height) - 1) > TOLERANCE and aspect == "refuse":
    raise FramesError(f"the frames are {size} (aspect {src_aspect:.3f}) but the model takes "
                      f"{width}x{height} ({width / height:.3f}); pass --aspect=crop to "
                      f"centre-crop them to the model's aspect ratio")
  notes = []
  if fx is None:
    if src_aspect > width / height:
      crop_w, crop_h = src_h * width / height, float(src_h)
    else:
      crop_w, crop_h = float(src_w), src_w * height / width
    if abs(src_aspect / (width / height) - 1) > TOLERANCE:
      notes.append(f"frames of {size} (aspect {src_aspect:.3f}) are centre-cropped to the "
                   f"model's aspect ratio ({width}x{height}, {width / height:.3f}): the central "
                   f"{crop_w:.0f}x{crop_h:.0f} pixels, then resized (--aspect=refuse refuses "
                   f"them instead)")
    if (src_h, src_w) != (height, width) and model_fovy_deg is not None:
      notes.append(f"the recorded camera's field of view is unknown, so the {size} frames are "
                   f"taken to show the model's {model_fovy_deg:g} deg (vertical, after any "
                   f"crop); pass --fov=DEG (vertical) or --intrinsics=fx,fy,cx,cy so they are "
                   f"cropped to its view")
    return View(cx, cy, crop_w, crop_h), notes
  if model_fovy_deg is None:
    raise FramesError("the model's field of view is needed to crop to it (camera.fovy_deg)")
  ty = math.tan(math.radians(model_fovy_deg) / 2)
  half_x, half_y = ty * width / height * fx, ty * fy         # the model's view, source pixels
  scale = min(1.0, min(cx, src_w - cx) / half_x, min(cy, src_h - cy) / half_y)
  deg = lambda t: math.degrees(2 * math.atan(t))
  src_fov = f"{deg(src_w / 2 / fx):.1f}x{deg(src_h / 2 / fy):.1f} deg"
  model_fov = f"{deg(ty * width / height):.1f}x{model_fovy_deg:.1f} deg"
  view = View(cx, cy, 2 * half_x * scale, 2 * half_y * scale)
  if scale < 1 - TOLERANCE:
    notes.append(f"the recorded camera sees {src_fov} (horizontal x vertical, about its "
                 f"principal point), narrower than the {model_fov} the model was trained on: the "
                 f"model sees less than it was trained on. The frames are cropped to its aspect "
                 f"ratio ({view.width:.0f}x{view.height:.0f} of {size} pixels) and scaled up, so "
                 f"obstacles look {1 / scale:.2f}x larger than to the trained camera; trust "
                 f"the predictions less")
  elif view.width < src_w * (1 - TOLERANCE) or view.height < src_h * (1 - TOLERANCE):
    notes.append(f"the recorded camera sees {src_fov}, wider than the model's {model_fov}: "
                 f"the frames are cropped to the model's field of view (the {view.width:.0f}x"
                 f"{view.height:.0f} pixels about the principal point, of {size}) before "
                 f"resizing")
  return view, notes


def sample_indices(view: View, src_h: int, src_w: int, height: int, width: int):
  """(rows (height,), cols (width,)): the recorded pixel under each model pixel's centre."""
  x = view.cx + (np.arange(width) + 0.5 - width / 2) * (view.width / width)
  y = view.cy + (np.arange(height) + 0.5 - height / 2) * (view.height / height)
  return (np.clip(np.floor(y), 0, src_h - 1).astype(np.intp),
          np.clip(np.floor(x), 0, src_w - 1).astype(np.intp))


def read_frames(folder, height: int, width: int, model_fovy_deg: float | None = None,
                fovy_deg: float | None = None, intrinsics=None, depth_unit: str = "m",
                aspect: str = "crop") -> tuple[np.ndarray, list[pathlib.Path]]:
  """(N, height, width) uint16 mm frames of a folder, as the model's camera would see them
  (see the module docstring), and their files. Warns about crops, fields of view and units."""
  _mm_per_unit(depth_unit)
  files = list_frames(folder)
  frames, medians, floats, size0, index = [], [], [], None, None
  for p in files:
    raw = read_depth(p)
    if size0 is None:
      size0 = raw.shape
      try:
        view, notes = model_view(*size0, height, width, model_fovy_deg, fovy_deg, intrinsics,
                                 aspect)
      except FramesError as e:
        raise FramesError(f"'{p}': {e}") from None
      for note in notes:
        warnings.warn(f"'{folder}': {note}", stacklevel=2)
      index = np.ix_(*sample_indices(view, *size0, height, width))
    elif raw.shape != size0:
      raise FramesError(f"'{p}' is {raw.shape[1]}x{raw.shape[0]} but '{files[0].name}' is "
                        f"{size0[1]}x{size0[0]}: all frames of a folder must have one size")
    medians.append(median_depth_m(raw, depth_unit))
    floats.append(np.issubdtype(raw.dtype, np.floating))
    frames.append(to_mm(raw, depth_unit)[index])
  check_depth_unit(medians, floats, files, depth_unit)
  return np.stack(frames), files


def _rows(path):
  path = pathlib.Path(path)
  if not path.is_file():
    raise FramesError(f"'{path}' does not exist")
  with open(path, newline="") as f:
    rows = [r for r in csv.reader(f) if r and any(c.strip() for c in r)]
  if rows and not _is_number(rows[0][0]):
    rows = rows[1:]                                    # header
  return rows


def _is_number(s: str) -> bool:
  try:
    float(s)
    return True
  except ValueError:
    return False


VICTIM_COLUMNS = ("dx_m", "dy_m", "dz_m", "dist_m")
ODOMETRY_COLUMNS = ("vx_mps", "vy_mps", "vz_mps", "wx_radps", "wy_radps", "wz_radps")


def _read_vectors(path, num_frames: int, columns: tuple[str, ...], what: str) -> np.ndarray:
  """(N, len(columns)) float32 from a CSV with one row per frame ([frame,] then the columns)."""
  rows = _rows(path)
  if len(rows) != num_frames:
    raise FramesError(f"'{path}' has {len(rows)} {what} rows but the folder has {num_frames} "
                      f"frames: one row per frame is needed")
  k = len(columns)
  if any(len(r) not in (k, k + 1) for r in rows):
    raise FramesError(f"'{path}': each row must be [frame,] {', '.join(columns)}")
  try:
    return np.asarray([[float(c) for c in r[-k:]] for r in rows], np.float32).reshape(num_frames, k)
  except ValueError as e:
    raise FramesError(f"'{path}': {what} rows must be numbers ({e})") from e


def read_victims(path, num_frames: int) -> np.ndarray:
  """(N, 4) float32 victim vectors (dx, dy, dz, dist) metres from a CSV with one row per frame."""
  return _read_vectors(path, num_frames, VICTIM_COLUMNS, "victim")


def read_odometry(path, num_frames: int) -> np.ndarray:
  """(N, 6) float32 odometry (velocity m/s, angular velocity rad/s, heading frame: x forward,
  y left, z up) from a CSV with one row per frame."""
  return _read_vectors(path, num_frames, ODOMETRY_COLUMNS, "odometry")


def read_labels(path, num_frames: int, action_names: list[str]) -> np.ndarray:
  """(N,) int32 ground-truth label ids from a CSV (label id or action name per row)."""
  rows = _rows(path)
  if len(rows) != num_frames:
    raise FramesError(f"'{path}' has {len(rows)} label rows but the folder has {num_frames} "
                      f"frames: one row per frame is needed")
  out = []
  for i, r in enumerate(rows):
    cell = r[1] if len(r) > 1 else r[0]
    if _is_number(cell):
      v = int(float(cell))
    elif r[-1].strip() in action_names:
      v = action_names.index(r[-1].strip())
    else:
      raise FramesError(f"'{path}' row {i}: '{cell}' is neither a label id nor one of "
                        f"{action_names}")
    if not 0 <= v < len(action_names):
      raise FramesError(f"'{path}' row {i}: label {v} outside 0..{len(action_names) - 1}")
    out.append(v)
  return np.asarray(out, np.int32)


def write_sample_folder(dataset_dir, split: str, episode: int, out_dir) -> pathlib.Path:
  """Writes one episode of a generated dataset as 16-bit PNGs + victims.csv + odometry.csv +
  labels.csv + actions.csv (the action flown after each frame, the flight log)."""
  from jaxnav.data import dataset
  from jaxnav.files import folder_written_whole
  data = dataset.load_split(dataset_dir, split)
  sel = np.flatnonzero(data["episode"] == episode)
  if sel.size == 0:
    raise FramesError(f"split '{split}' of '{dataset_dir}' has no episode {episode} "
                      f"(it has {sorted(set(int(e) for e in data['episode']))})")
  sel = sel[np.argsort(data["step"][sel], kind="stable")]
  names = list(dataset.manifest(dataset_dir)["action_names"])
  odometry = dataset.odometry({k: data[k][sel] for k in ("quat", "vel", "ang_vel")})
  out = pathlib.Path(out_dir)
  tables = {name: [["frame", *columns]] for name, columns in (
      ("victims", VICTIM_COLUMNS), ("odometry", ODOMETRY_COLUMNS),
      ("labels", ("label", "action")), ("actions", ("label", "action")))}
  with folder_written_whole(out) as tmp:     # a kill leaves no half-written recording
    for k, i in enumerate(sel):
      depth = np.asarray(data["depth_mm"][i], np.uint16).reshape(data["depth_mm"].shape[1:3])
      write_png(tmp / f"frame_{k:05d}.png", depth)
      tables["victims"].append([k] + [f"{float(x):.6f}" for x in data["victim"][i]])
      tables["odometry"].append([k] + [f"{float(x):.6f}" for x in odometry[k]])
      lab, flown = int(data["label"][i]), int(data["executed"][i])
      tables["labels"].append([k, lab, names[lab]])
      tables["actions"].append([k, flown, names[flown]])
    for name, rows in tables.items():
      with open(tmp / f"{name}.csv", "w", newline="") as f:
        csv.writer(f).writerows(rows)
  return out
