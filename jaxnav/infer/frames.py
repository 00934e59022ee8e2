"""Folders of depth frames for `predict`: read, validate, resize; and export a simulator episode.

A frames folder holds one file per frame, taken in natural order (frame2 < frame10):
  *.png            16-bit single-channel, millimetres, 0 = no return
  *.exr *.tif(f)   32-bit float single-channel, metres (read with cv2.IMREAD_UNCHANGED)
  *.npy            (H, W) or (H, W, 1): uint16 millimetres, or float metres
NaN, inf and negative depths count as no return (0). Frames are resized to the model input
with nearest-neighbour interpolation: averaging across a depth edge would invent surfaces
halfway between foreground and background. Files named *.csv, *.json, *.txt, *.md and hidden
files are skipped (side files such as victims.csv); any other file is refused, as are mixed
sizes, 3-channel and 8-bit images, and an empty folder. Errors name the file.

Side files (optional): victims.csv, one row per frame, `frame,dx_m,dy_m,dz_m,dist_m` (heading
frame, metres; the frame column and header are optional); labels.csv, `frame,label[,action]`
(label id, or action name in the last column).
"""

from __future__ import annotations

import csv
import pathlib
import re

import cv2
import numpy as np

from jaxnav.errors import FramesError

IMAGE_EXTS = (".png", ".exr", ".tif", ".tiff", ".npy")
SKIP_EXTS = (".csv", ".json", ".txt", ".md")
MAX_MM = 65535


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


def read_depth_mm(path) -> np.ndarray:
  """One frame as (H, W) uint16 millimetres, 0 = no return."""
  path = pathlib.Path(path)
  if path.suffix.lower() == ".npy":
    try:
      arr = np.load(path, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - any unreadable file gets the same message
      raise FramesError(f"'{path}' is not a readable .npy array ({e})") from e
  else:
    arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if arr is None:
      raise FramesError(f"'{path}' could not be decoded as an image")
  if arr.ndim == 3 and arr.shape[2] == 1:
    arr = arr[..., 0]
  if arr.ndim != 2:
    raise FramesError(f"'{path}' has shape {arr.shape}: expected one depth channel (H, W); "
                      f"colour images are not depth")
  if arr.dtype == np.uint16:
    return arr
  if arr.dtype in (np.uint8, np.int8):
    raise FramesError(f"'{path}' is an 8-bit image: depth must be 16-bit millimetres or float "
                      f"metres (an 8-bit visualisation has lost the range)")
  if np.issubdtype(arr.dtype, np.floating):
    m = arr.astype(np.float64)
    m = np.where(np.isfinite(m) & (m > 0), m, 0.0)
    return np.clip(np.round(m * 1000.0), 0, MAX_MM).astype(np.uint16)
  if np.issubdtype(arr.dtype, np.integer):   # e.g. int32 millimetres
    return np.clip(arr, 0, MAX_MM).astype(np.uint16)
  raise FramesError(f"'{path}' has dtype {arr.dtype}: expected uint16 mm or float metres")


def read_frames(folder, height: int, width: int) -> tuple[np.ndarray, list[pathlib.Path]]:
  """(N, height, width) uint16 mm frames of a folder (nearest resize) and their files."""
  files = list_frames(folder)
  frames, size0 = [], None
  for p in files:
    d = read_depth_mm(p)
    if size0 is None:
      size0 = d.shape
    elif d.shape != size0:
      raise FramesError(f"'{p}' is {d.shape[1]}x{d.shape[0]} but '{files[0].name}' is "
                        f"{size0[1]}x{size0[0]}: all frames of a folder must have one size")
    if d.shape != (height, width):
      d = cv2.resize(d, (width, height), interpolation=cv2.INTER_NEAREST)
    frames.append(d)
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
