"""Reference z-depth from MuJoCo's C `mj_multiRay` (float64), single- or multi-threaded."""

from __future__ import annotations

import concurrent.futures
import copy
import ctypes
import glob
import os
import threading
from typing import Sequence

import mujoco
import numpy as np

from jaxnav.render.raycast import CameraSpec, ray_directions


def _load_c_multiray():
  """`mj_multiRay` from the loaded libmujoco through ctypes, which drops the GIL
  for the call (the pybind binding in mujoco 4.0.1 holds it); None if unavailable."""
  libs = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), 'libmujoco.so*')))
  if not libs or not hasattr(mujoco.MjData, '_address'):
    return None
  try:
    fn = ctypes.CDLL(libs[-1]).mj_multiRay
  except (OSError, AttributeError):
    return None
  ptr = ctypes.c_void_p
  # (m, d, pnt, vec, geomgroup, flg_static, bodyexclude, geomid, dist, normal, nray, cutoff)
  fn.argtypes = [ptr, ptr, ptr, ptr, ptr, ctypes.c_bool, ctypes.c_int, ptr, ptr, ptr,
                 ctypes.c_int, ctypes.c_double]
  fn.restype = None
  return fn


_C_MULTIRAY = _load_c_multiray()


def _multiray(m, d, pnt, vec, geomgroup, bodyexclude, geomid, dist, cutoff, release_gil):
  nray = dist.shape[0]
  if release_gil and _C_MULTIRAY is not None:
    _C_MULTIRAY(m._address, d._address, pnt.ctypes.data, vec.ctypes.data,
                None if geomgroup is None else geomgroup.ctypes.data, True, int(bodyexclude),
                geomid.ctypes.data, dist.ctypes.data, None, nray, float(cutoff))
  else:
    mujoco.mj_multiRay(m, d, pnt, vec, geomgroup, 1, int(bodyexclude), geomid, dist, None,
                       nray, float(cutoff))


def _prepare(spec: CameraSpec, geomgroup):
  dirs = ray_directions(spec)                      # (P, 3) unit, camera frame
  cos = -dirs[:, 2]                                # z-depth per unit distance
  cutoff = spec.max_range_m / cos.min() * 1.001    # metres along the ray
  group = None if geomgroup is None else np.ascontiguousarray(geomgroup, np.uint8).reshape(6)
  return dirs, cos, cutoff, group


def _frame(m, d, cam_pos, cam_mat, spec, dirs, cos, cutoff, group, bodyexclude, release_gil):
  rot = np.asarray(cam_mat, np.float64).reshape(3, 3)
  vec = np.ascontiguousarray(dirs @ rot.T).ravel()
  pnt = np.ascontiguousarray(cam_pos, np.float64).reshape(3)
  geomid = np.zeros(dirs.shape[0], np.int32)
  dist = np.zeros(dirs.shape[0], np.float64)
  _multiray(m, d, pnt, vec, group, bodyexclude, geomid, dist, cutoff, release_gil)
  depth = dist * cos
  depth = np.where((dist >= 0) & (depth <= spec.max_range_m), depth, 0.0)
  return depth.reshape(spec.height, spec.width)


def multiray_depth(m: mujoco.MjModel, d: mujoco.MjData, cam_pos: np.ndarray,
                   cam_mat: np.ndarray, spec: CameraSpec, bodyexclude: int = -1,
                   geomgroup: Sequence[int] | None = None) -> np.ndarray:
  """(H, W) float64 z-depth, metres, from `mj_multiRay`; 0 = no return within range.

  `d` must hold current poses (after mj_forward/mj_kinematics); `m` must be the
  compiled model with the true sizes (MuJoCo culls rays with its bounding
  volumes). cam_mat is camera-to-world (MuJoCo `cam_xmat`).
  """
  dirs, cos, cutoff, group = _prepare(spec, geomgroup)
  return _frame(m, d, cam_pos, cam_mat, spec, dirs, cos, cutoff, group, bodyexclude, False)


def multiray_depth_many(m: mujoco.MjModel, datas: mujoco.MjData | Sequence[mujoco.MjData],
                        cam_pos: np.ndarray, cam_mat: np.ndarray, spec: CameraSpec,
                        bodyexclude: int = -1, geomgroup: Sequence[int] | None = None,
                        threads: int | None = None) -> np.ndarray:
  """(F, H, W) float64 reference depth of F frames on a thread pool.

  Args:
    m: compiled model (true sizes).
    datas: one MjData shared by all frames, or a sequence of F (one per frame).
    cam_pos: (F, 3) camera positions, metres.
    cam_mat: (F, 3, 3) camera-to-world rotations.
    spec, bodyexclude, geomgroup: as in `multiray_depth`.
    threads: worker threads (default os.cpu_count()); each works on its own
      copy of the frame's MjData, since mj_multiRay uses the data's stack.
  """
  cam_pos = np.asarray(cam_pos, np.float64).reshape(-1, 3)
  cam_mat = np.asarray(cam_mat, np.float64).reshape(-1, 3, 3)
  frames = cam_pos.shape[0]
  if cam_mat.shape[0] != frames:
    raise ValueError(f'cam_pos has {frames} frames but cam_mat has {cam_mat.shape[0]}')
  if isinstance(datas, mujoco.MjData):
    datas = [datas] * frames
  elif len(datas) != frames:
    raise ValueError(f'datas has {len(datas)} entries, expected 1 or {frames}')
  threads = (os.cpu_count() or 1) if threads is None else int(threads)
  if threads <= 0:
    raise ValueError(f'threads must be positive, got {threads}')
  dirs, cos, cutoff, group = _prepare(spec, geomgroup)
  local = threading.local()

  def render(i):
    src = datas[i]
    if getattr(local, 'src', None) is not src:   # private copy per thread and source
      local.src, local.data = src, copy.copy(src)
    return _frame(m, local.data, cam_pos[i], cam_mat[i], spec, dirs, cos, cutoff, group,
                  bodyexclude, True)

  out = np.zeros((frames, spec.height, spec.width), np.float64)
  with concurrent.futures.ThreadPoolExecutor(max_workers=threads) as pool:
    for i, depth in enumerate(pool.map(render, range(frames))):
      out[i] = depth
  return out
