"""Batched ray-cast z-depth of primitive scenes: frustum culling + fused ray tests."""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav.numerics import full_precision
from jaxnav.scene.geometry import Primitives

TYPES = ('sphere', 'ellipsoid', 'capsule', 'box')  # order of `candidates`
# Per-frame candidate budget per type. In-view maxima measured over ~6k frames
# of 540-geom forests (50x50 m, 64x64, fovy 60, 12 m, camera z 1-4 m) were
# (16, 25, 22, 20): these defaults gave no overflow there.
DEFAULT_CANDIDATES = (20, 32, 24, 24)
_BEHIND = 1e3  # metres; camera-frame +z (behind the camera) for unused slots


@dataclasses.dataclass(frozen=True)
class CameraSpec:
  """Static camera description; hashable, so it can be a jit static argument."""

  width: int = 64              # pixels
  height: int = 64             # pixels
  fovy_deg: float = 60.0       # vertical field of view, degrees
  max_range_m: float = 12.0    # z-depth beyond this is "no return" (0)
  candidates: tuple[int, int, int, int] = DEFAULT_CANDIDATES  # per TYPES

  def __post_init__(self):
    for name in ('width', 'height'):
      value = getattr(self, name)
      if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
        raise ValueError(f'CameraSpec.{name} must be a positive int, got {value!r}')
      object.__setattr__(self, name, int(value))
    fovy = float(self.fovy_deg)
    if not 0.0 < fovy < 180.0:
      raise ValueError(f'CameraSpec.fovy_deg must lie in (0, 180), got {self.fovy_deg!r}')
    object.__setattr__(self, 'fovy_deg', fovy)
    max_range = float(self.max_range_m)
    if not (max_range > 0.0 and math.isfinite(max_range)):
      raise ValueError(f'CameraSpec.max_range_m must be positive and finite, got {self.max_range_m!r}')
    object.__setattr__(self, 'max_range_m', max_range)
    cands = tuple(self.candidates)
    if len(cands) != len(TYPES) or any(
        isinstance(c, bool) or not isinstance(c, (int, np.integer)) or c < 0 for c in cands):
      raise ValueError(
          f'CameraSpec.candidates must be {len(TYPES)} non-negative ints {TYPES}, '
          f'got {self.candidates!r}')
    object.__setattr__(self, 'candidates', tuple(int(c) for c in cands))


def intrinsics(spec: CameraSpec) -> tuple[float, float, float, float]:
  """Pinhole intrinsics (fx, fy, cx, cy) in pixels; square pixels, fovy vertical."""
  fy = 0.5 * spec.height / math.tan(math.radians(spec.fovy_deg) / 2)
  return fy, fy, 0.5 * spec.width, 0.5 * spec.height


def _pixel_uv(spec: CameraSpec) -> tuple[np.ndarray, np.ndarray]:
  """Camera-frame ray (u, v, -1) through each pixel centre, row-major, row 0 on top."""
  fx, fy, cx, cy = intrinsics(spec)
  cols, rows = np.meshgrid(np.arange(spec.width), np.arange(spec.height))
  u = (cols.ravel() + 0.5 - cx) / fx
  v = -(rows.ravel() + 0.5 - cy) / fy
  return u, v


def ray_directions(spec: CameraSpec) -> np.ndarray:
  """Unit rays (H*W, 3) in the MuJoCo camera frame (looks along -z, +y up, +x right)."""
  u, v = _pixel_uv(spec)
  d = np.stack([u, v, -np.ones_like(u)], axis=-1)
  return d / np.linalg.norm(d, axis=-1, keepdims=True)


def depth_to_mm(depth_m: jax.Array) -> jax.Array:
  """Metres -> uint16 millimetres, rounded to nearest; 0 stays 0, clipped at 65535."""
  mm = jnp.round(jnp.asarray(depth_m, jnp.float32) * 1000.0)
  return jnp.clip(mm, 0, 65535).astype(jnp.uint16)


def mm_to_depth(depth_mm: jax.Array) -> jax.Array:
  """uint16 millimetres -> float32 metres (0 = no return)."""
  return jnp.asarray(depth_mm).astype(jnp.float32) * 1e-3


# ---------------------------------------------------------------------------
# Culling: bounding spheres against the view frustum and range.


def _in_view(p: jax.Array, radius: jax.Array, spec: CameraSpec) -> jax.Array:
  """(N,) bool: bounding sphere (camera-frame centre p, radius) may be visible."""
  fx, fy, cx, cy = intrinsics(spec)
  tan_x, tan_y = cx / fx, cy / fy
  nx, ny = math.hypot(1.0, tan_x), math.hypot(1.0, tan_y)
  x, y, z = p[:, 0], p[:, 1], p[:, 2]
  ok = -z - radius <= spec.max_range_m          # nearest z-depth within range
  ok &= -z + radius >= 0.0                      # not entirely behind the camera
  ok &= (x + z * tan_x) <= radius * nx          # right plane
  ok &= (-x + z * tan_x) <= radius * nx         # left plane
  ok &= (y + z * tan_y) <= radius * ny          # top plane
  ok &= (-y + z * tan_y) <= radius * ny         # bottom plane
  return ok


def _select(p: jax.Array, radius: jax.Array, k: int, spec: CameraSpec):
  """Indices of the nearest k in-view geoms, their validity, and the overflow count."""
  visible = _in_view(p, radius, spec)
  n = p.shape[0]
  if k >= n:
    return jnp.arange(n), visible, jnp.zeros((), jnp.int32)
  near = jnp.linalg.norm(p, axis=-1) - radius   # metres to the bounding sphere
  key = jnp.where(visible, -near, -jnp.inf)
  vals, idx = jax.lax.top_k(key, k)
  overflow = jnp.maximum(jnp.sum(visible, dtype=jnp.int32) - k, 0)
  return idx, vals > -jnp.inf, overflow


def _mask(valid, value, fallback):
  """Per-candidate where(), broadcasting `valid` (K,) over trailing dims."""
  valid = valid.reshape(valid.shape + (1,) * (value.ndim - 1))
  return jnp.where(valid, value, jnp.asarray(fallback, value.dtype))


# ---------------------------------------------------------------------------
# Ray tests. Rays are (u, v, -1) in the camera frame from the origin, so the ray
# parameter t is the z-depth. Each candidate geom is reduced to a few scalars
# (a row of `params`) and the depth is a running min over candidates, one fused
# elementwise pass over the pixels per candidate: no pixels x candidates buffers.


def _quadric_root(a, b, c, disc):
  """First non-negative root of a t^2 - 2 b t + c = 0 (inf if none), a > 0.

  `disc` = b^2 - a c, computed by the caller without cancellation. The near
  root is written as c / (b + s) (stable); the far root, used when the origin
  is inside (c < 0), as (b + s) / a.
  """
  s = jnp.sqrt(jnp.maximum(disc, 0.0))
  outside = c > 0
  t = jnp.where(outside, c, b + s) / jnp.where(outside, b + s, a)
  return jnp.where((disc >= 0) & (t > 0), t, jnp.inf)


def _sphere_params(p, radius):
  c = jnp.sum(p * p, -1) - radius * radius
  return jnp.concatenate([p, jnp.stack([c, radius * radius], -1)], -1)  # (K, 5)


def _sphere_t(px, k):
  p0, p1, p2, c, r2 = k
  b = px.u * p0 + px.v * p1 - p2
  # b^2 - a c = |d|^2 r^2 - |d x p|^2 (Lagrange), accurate near silhouettes.
  cx = px.v * p2 + p1
  cy = -px.u * p2 - p0
  cz = px.u * p1 - px.v * p0
  return _quadric_root(px.dd, b, c, px.dd * r2 - (cx * cx + cy * cy + cz * cz))


def _ellipsoid_params(p, mat, radii):
  # Unit-sphere space x' = L^T x with L = M diag(1/r); A = L L^T in the camera frame.
  lmat = mat / radii[:, None, :]
  amat = jnp.einsum('kij,klj->kil', lmat, lmat)
  ap = jnp.einsum('kij,kj->ki', amat, p)
  pl = jnp.einsum('kji,kj->ki', lmat, p)              # p'
  c = jnp.sum(pl * pl, -1) - 1.0
  # d' x p' = G d with G = -[p']_x L^T.
  zero = jnp.zeros_like(c)
  skew = jnp.stack([jnp.stack([zero, -pl[:, 2], pl[:, 1]], -1),
                    jnp.stack([pl[:, 2], zero, -pl[:, 0]], -1),
                    jnp.stack([-pl[:, 1], pl[:, 0], zero], -1)], -2)
  gmat = -jnp.einsum('kij,klj->kil', skew, lmat)
  return jnp.concatenate([
      jnp.stack([amat[:, 2, 2], amat[:, 0, 0], amat[:, 1, 1], 2 * amat[:, 0, 1],
                 -2 * amat[:, 0, 2], -2 * amat[:, 1, 2]], -1),
      ap, c[:, None], gmat.reshape(-1, 9)], -1)       # (K, 19)


def _ellipsoid_t(px, k):
  a = k[0] + k[1] * px.uu + k[2] * px.vv + k[3] * px.uv + k[4] * px.u + k[5] * px.v
  b = px.u * k[6] + px.v * k[7] - k[8]
  g = k[10:19]
  cx = px.u * g[0] + px.v * g[1] - g[2]
  cy = px.u * g[3] + px.v * g[4] - g[5]
  cz = px.u * g[6] + px.v * g[7] - g[8]
  return _quadric_root(a, b, k[9], a - (cx * cx + cy * cy + cz * cz))


def _capsule_params(p, mat, radius, half):
  # Local frame: mat columns (camera frame) are x, y and the axis w.
  ex, ey, w = mat[:, :, 0], mat[:, :, 1], mat[:, :, 2]
  qx, qy, pw = jnp.sum(p * ex, -1), jnp.sum(p * ey, -1), jnp.sum(p * w, -1)
  pp = jnp.sum(p * p, -1)
  r2 = radius * radius
  c_cyl = qx * qx + qy * qy - r2             # < 0: camera inside the infinite cylinder
  inside_cyl = c_cyl <= 0
  beyond = inside_cyl & (jnp.abs(pw) > half)  # ... and past one end
  on_segment = inside_cyl & ~beyond          # ... and inside the capsule
  return jnp.concatenate([ex, ey, w, jnp.stack(
      [qx, qy, pw, r2, c_cyl, pp + half * half - r2, 2.0 * half * pw, half,
       beyond.astype(p.dtype), on_segment.astype(p.dtype)], -1)], -1)  # (K, 19)


def _capsule_t(px, k):
  """min(cylinder root within the segment, root of the end sphere on the ray's side).

  The end sphere is the one at the infinite-cylinder entry (or at the camera
  when it is inside the infinite cylinder past an end, or at the exit when it
  is inside the capsule); this matches mj_ray without hemisphere tests.
  """
  qx, qy, pw, r2, c_cyl, c0, c1, half, beyond, on_segment = k[9:19]
  dx = px.u * k[0] + px.v * k[1] - k[2]      # ray in the capsule frame
  dy = px.u * k[3] + px.v * k[4] - k[5]
  du = px.u * k[6] + px.v * k[7] - k[8]      # ... along the axis
  # Discriminants via Lagrange's identity, b^2 - a c = |d|^2 r^2 - |d x q|^2,
  # which keeps float32 accuracy near silhouettes of distant geoms.
  a = dx * dx + dy * dy
  b = dx * qx + dy * qy
  cross_z = dx * qy - dy * qx
  disc = a * r2 - cross_z * cross_z
  s = jnp.sqrt(jnp.maximum(disc, 0.0))
  outside = c_cyl > 0
  t_cyl = jnp.where(outside, c_cyl, b + s) / jnp.where(outside, b + s, a)
  s_cyl = t_cyl * du - pw                    # axial coordinate at the root, metres
  cyl = jnp.where((disc >= 0) & (t_cyl > 0) & (jnp.abs(s_cyl) <= half), t_cyl, jnp.inf)
  t_sel = jnp.where(beyond > 0, 0.0, jnp.clip(t_cyl, 0.0, px.t_cap))
  sign = jnp.where(t_sel * du - pw >= 0, 1.0, -1.0)
  pz = pw + sign * half                      # end-sphere centre: (qx, qy, pz) locally
  b_s = b + du * pz
  c_s = c0 + sign * c1
  cross_x = dy * pz - du * qy
  cross_y = du * qx - dx * pz
  disc_s = px.dd * r2 - (cross_x * cross_x + cross_y * cross_y + cross_z * cross_z)
  s_s = jnp.sqrt(jnp.maximum(disc_s, 0.0))
  far = (on_segment > 0) | (c_s <= 0)        # camera inside: exit root
  t_end = jnp.where(far, b_s + s_s, c_s) / jnp.where(far, px.dd, b_s + s_s)
  end = jnp.where((disc_s >= 0) & (t_end > 0), t_end, jnp.inf)
  return jnp.minimum(cyl, end)


def _box_params(p, mat, half):
  # mat columns are the box axes in the camera frame; q = camera origin in box frame.
  q = -jnp.einsum('kij,ki->kj', mat, p)
  per_axis = [jnp.stack([mat[:, 0, j], mat[:, 1, j], mat[:, 2, j],
                         -half[:, j] - q[:, j], half[:, j] - q[:, j]], -1) for j in range(3)]
  return jnp.concatenate(per_axis, -1)                               # (K, 15)


def _box_t(px, k):
  """Slab method in the box frame."""
  tnear = tfar = None
  for j in range(3):
    e0, e1, e2, lo_face, hi_face = k[5 * j:5 * j + 5]
    inv = 1.0 / (px.u * e0 + px.v * e1 - e2)
    t1, t2 = lo_face * inv, hi_face * inv
    lo, hi = jnp.minimum(t1, t2), jnp.maximum(t1, t2)
    tnear = lo if tnear is None else jnp.maximum(tnear, lo)
    tfar = hi if tfar is None else jnp.minimum(tfar, hi)
  t = jnp.where(tnear > 0, tnear, tfar)
  return jnp.where((tnear <= tfar) & (tfar > 0), t, jnp.inf)


@struct.dataclass
class _Pixels:
  u: jax.Array      # (P,) camera-frame ray x (ray is (u, v, -1))
  v: jax.Array      # (P,)
  uu: jax.Array
  vv: jax.Array
  uv: jax.Array
  dd: jax.Array     # |(u, v, -1)|^2
  t_cap: float = struct.field(pytree_node=False, default=1e4)


_UNROLL = 2  # candidates per fused loop step (CPU: 2-4 fastest; 2 compiles faster)


def _min_over(kernel, px, params, acc):
  """acc = min(acc, kernel(px, params[k]) over candidates k).

  A fori_loop (unrolled `_UNROLL`x) keeps compile time low and makes each step
  one fused pass over the pixels, which XLA:CPU splits across cores.
  """
  n_cand, n_par = params.shape
  if n_cand == 0:
    return acc

  def body(k, acc):
    row = jax.lax.dynamic_index_in_dim(params, k, 0, keepdims=False)
    return jnp.minimum(acc, kernel(px, [row[i] for i in range(n_par)]))

  return jax.lax.fori_loop(0, n_cand, body, acc, unroll=min(_UNROLL, n_cand))


@full_precision
def _render(prims: Primitives, cam_pos, cam_mat, spec: CameraSpec):
  f32 = jnp.float32
  cam_pos = jnp.asarray(cam_pos, f32).reshape(3)
  rot = jnp.asarray(cam_mat, f32).reshape(3, 3)   # camera -> world
  u_np, v_np = _pixel_uv(spec)
  dd_np = u_np ** 2 + v_np ** 2 + 1.0
  c = lambda x: jnp.asarray(x, f32)
  px = _Pixels(u=c(u_np), v=c(v_np), uu=c(u_np * u_np), vv=c(v_np * v_np), uv=c(u_np * v_np),
               dd=c(dd_np), t_cap=float(2.0 * spec.max_range_m * np.sqrt(dd_np.max())))

  def to_cam(pos):
    return (jnp.asarray(pos, f32) - cam_pos) @ rot     # R^T (x - o), metres

  def rot_to_cam(mat):
    return jnp.einsum('ji,njk->nik', rot, jnp.asarray(mat, f32))

  eye = jnp.eye(3, dtype=f32)
  behind = jnp.array([0.0, 0.0, _BEHIND], f32)
  none = jnp.zeros((), jnp.int32)

  # Ground plane z = ground_z (one-sided, seen from above as in MuJoCo).
  dz = rot[2, 0] * px.u + rot[2, 1] * px.v - rot[2, 2]
  t_ground = (jnp.asarray(prims.ground_z, f32) - cam_pos[2]) / dz
  depth = jnp.where((dz < 0) & (t_ground >= 0), t_ground, jnp.inf)

  k_s, k_e, k_c, k_b = spec.candidates
  overflow = [none] * 4
  if prims.sphere_pos.shape[0]:
    p = to_cam(prims.sphere_pos)
    r = c(prims.sphere_radius)
    idx, ok, overflow[0] = _select(p, r, k_s, spec)
    params = _sphere_params(_mask(ok, p[idx], behind), _mask(ok, r[idx], 1.0))
    depth = _min_over(_sphere_t, px, params, depth)
  if prims.ellipsoid_pos.shape[0]:
    p = to_cam(prims.ellipsoid_pos)
    radii = c(prims.ellipsoid_radii)
    idx, ok, overflow[1] = _select(p, jnp.max(radii, -1), k_e, spec)
    params = _ellipsoid_params(_mask(ok, p[idx], behind),
                               _mask(ok, rot_to_cam(prims.ellipsoid_mat[idx]), eye),
                               _mask(ok, radii[idx], 1.0))
    depth = _min_over(_ellipsoid_t, px, params, depth)
  if prims.capsule_pos.shape[0]:
    p = to_cam(prims.capsule_pos)
    r = c(prims.capsule_radius)
    h = c(prims.capsule_half_length)
    idx, ok, overflow[2] = _select(p, r + h, k_c, spec)
    params = _capsule_params(_mask(ok, p[idx], behind),
                             _mask(ok, rot_to_cam(prims.capsule_mat[idx]), eye[:, [1, 2, 0]]),
                             _mask(ok, r[idx], 1.0), _mask(ok, h[idx], 0.0))
    depth = _min_over(_capsule_t, px, params, depth)
  if prims.box_pos.shape[0]:
    p = to_cam(prims.box_pos)
    half = c(prims.box_half)
    idx, ok, overflow[3] = _select(p, jnp.linalg.norm(half, axis=-1), k_b, spec)
    params = _box_params(_mask(ok, p[idx], behind),
                         _mask(ok, rot_to_cam(prims.box_mat[idx]), eye),
                         _mask(ok, half[idx], 1.0))
    depth = _min_over(_box_t, px, params, depth)

  depth = jnp.where(depth <= spec.max_range_m, depth, 0.0).astype(f32)
  return depth.reshape(spec.height, spec.width), jnp.stack(overflow)


@functools.partial(jax.jit, static_argnames=('spec', 'return_overflow'))
def render_depth(prims: Primitives, cam_pos: jax.Array, cam_mat: jax.Array,
                 spec: CameraSpec, return_overflow: bool = False):
  """Renders one z-depth image.

  Args:
    prims: world-frame geometry of one world.
    cam_pos: (3,) camera position, metres.
    cam_mat: (3, 3) or (9,) camera-to-world rotation (MuJoCo `cam_xmat`).
    spec: static camera description.
    return_overflow: also return the (4,) int32 count, per type in `TYPES`, of
      in-view geoms dropped because they exceeded `spec.candidates`.

  Returns:
    (H, W) float32 z-depth in metres (MuJoCo depth-buffer convention, distance
    along the optical axis), 0 where nothing is hit within `max_range_m`; and
    the overflow counts if requested.
  """
  depth, overflow = _render(prims, cam_pos, cam_mat, spec)
  return (depth, overflow) if return_overflow else depth


@functools.partial(jax.jit, static_argnames=('spec', 'chunk_size', 'return_overflow'))
def render_depth_batch(prims_batched: Primitives, cam_pos: jax.Array, cam_mat: jax.Array,
                       spec: CameraSpec, chunk_size: int | None = None,
                       return_overflow: bool = False):
  """`render_depth` over B worlds: prims leaves (B, ...), cam_pos (B, 3), cam_mat (B, 3, 3).

  With `chunk_size`, worlds are processed `chunk_size` at a time with
  `jax.lax.map`, bounding the intermediate buffers XLA allocates.
  Returns (B, H, W) float32 [and (B, 4) int32 overflow counts].
  """
  if chunk_size is not None and chunk_size <= 0:
    raise ValueError(f'chunk_size must be a positive int or None, got {chunk_size!r}')
  fn = jax.vmap(lambda prims, pos, mat: _render(prims, pos, mat, spec))
  batch = cam_pos.shape[0]
  if chunk_size is None or chunk_size >= batch:
    depth, overflow = fn(prims_batched, cam_pos, cam_mat)
  else:
    # Pad to whole chunks (repeating world 0) so the renderer is compiled once.
    n_chunks = -(-batch // chunk_size)
    pad = n_chunks * chunk_size - batch

    def to_chunks(x):
      x = jnp.asarray(x)
      x = jnp.concatenate([x, jnp.broadcast_to(x[:1], (pad,) + x.shape[1:])]) if pad else x
      return x.reshape((n_chunks, chunk_size) + x.shape[1:])

    chunks = jax.tree.map(to_chunks, (prims_batched, cam_pos, cam_mat))
    depth, overflow = jax.lax.map(lambda args: fn(*args), chunks)
    depth = depth.reshape((-1,) + depth.shape[2:])[:batch]
    overflow = overflow.reshape((-1,) + overflow.shape[2:])[:batch]
  return (depth, overflow) if return_overflow else depth
