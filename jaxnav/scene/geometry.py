"""World-frame geometry of a scene's geoms, grouped by primitive type, and how MuJoCo geoms map to it.

`Primitives` is what the collision test, the expert and the renderer read: static-shape
arrays per primitive type. `GeomGroups` holds which MuJoCo geom ids are which type and
`gather`s one world's poses and sizes (mjx `Data`, per-world `geom_size`) into `Primitives`.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct


@struct.dataclass
class Primitives:
  """Static-shape geometry of one world, in world coordinates (metres).

  Each group may be empty (leading dimension 0). Rotation matrices map the
  geom's local frame to the world (MuJoCo's `geom_xmat` reshaped to 3x3).
  The ground is the infinite plane z = `ground_z`.
  """

  sphere_pos: jnp.ndarray        # (Ns, 3)
  sphere_radius: jnp.ndarray     # (Ns,)
  ellipsoid_pos: jnp.ndarray     # (Ne, 3)
  ellipsoid_mat: jnp.ndarray     # (Ne, 3, 3)
  ellipsoid_radii: jnp.ndarray   # (Ne, 3) semi-axes along local x, y, z
  capsule_pos: jnp.ndarray       # (Nc, 3)
  capsule_mat: jnp.ndarray       # (Nc, 3, 3) axis is the local z column
  capsule_radius: jnp.ndarray    # (Nc,)
  capsule_half_length: jnp.ndarray  # (Nc,) half length of the cylinder part
  box_pos: jnp.ndarray           # (Nb, 3)
  box_mat: jnp.ndarray           # (Nb, 3, 3)
  box_half: jnp.ndarray          # (Nb, 3) half extents along local axes
  ground_z: jnp.ndarray          # () height of the ground plane

NO_GROUND_Z = -1e9  # metres; ground far below everything: no ground hits
_SUPPORTED = {
    int(mujoco.mjtGeom.mjGEOM_SPHERE): 'sphere',
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): 'ellipsoid',
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): 'capsule',
    int(mujoco.mjtGeom.mjGEOM_BOX): 'box',
    int(mujoco.mjtGeom.mjGEOM_PLANE): 'plane',
}


def ray_visible_geoms(m: mujoco.MjModel) -> np.ndarray:
  """Ids of geoms `mj_ray` can hit: not transparent (rgba or material alpha 0)."""
  alpha = m.geom_rgba[:, 3].copy()
  has_mat = m.geom_matid >= 0
  alpha[has_mat] = m.mat_rgba[m.geom_matid[has_mat], 3]
  return np.flatnonzero(alpha != 0)


def _geom_label(m: mujoco.MjModel, g: int) -> str:
  name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
  return f'geom {g} ({name!r})' if name else f'geom {g}'


@dataclasses.dataclass(frozen=True, eq=False)
class GeomGroups:
  """Static geom ids per primitive type; `gather` turns poses into `Primitives`."""

  sphere: np.ndarray     # (Ns,) int geom ids
  ellipsoid: np.ndarray  # (Ne,)
  capsule: np.ndarray    # (Nc,)
  box: np.ndarray        # (Nb,)
  plane: np.ndarray      # (0,) or (1,): the ground

  @classmethod
  def from_model(cls, m: mujoco.MjModel,
                 geom_ids: Sequence[int] | np.ndarray | None = None) -> 'GeomGroups':
    """Groups `geom_ids` (default: `ray_visible_geoms(m)`) by type.

    Raises ValueError for unsupported geom types (cylinder, mesh, hfield, ...),
    for a plane that is not horizontal and facing up (+z), and for more than one
    plane. A finite plane is rendered as infinite (with a warning).
    """
    ids = ray_visible_geoms(m) if geom_ids is None else np.asarray(geom_ids, np.int64).ravel()
    if ids.size and (ids.min() < 0 or ids.max() >= m.ngeom):
      raise ValueError(f'geom_ids must lie in [0, {m.ngeom}), got {ids.min()}..{ids.max()}')
    if np.unique(ids).size != ids.size:
      raise ValueError('geom_ids contains duplicates')
    groups = {name: [] for name in _SUPPORTED.values()}
    for g in ids:
      kind = _SUPPORTED.get(int(m.geom_type[g]))
      if kind is None:
        type_name = mujoco.mjtGeom(m.geom_type[g]).name
        raise ValueError(f'{_geom_label(m, g)} has unsupported type {type_name}; the ray-cast '
                         f'renderer supports sphere, ellipsoid, capsule, box and one ground plane')
      groups[kind].append(int(g))
    planes = groups['plane']
    if len(planes) > 1:
      raise ValueError(f'at most one plane (the ground) is supported, got geoms {planes}')
    if planes:
      g = planes[0]
      d = mujoco.MjData(m)
      mujoco.mj_kinematics(m, d)
      normal = d.geom_xmat[g].reshape(3, 3)[:, 2]
      if not np.allclose(normal, [0.0, 0.0, 1.0], atol=1e-6):
        raise ValueError(f'plane {_geom_label(m, g)} must be horizontal and face +z, '
                         f'its normal is {normal}')
      if np.any(m.geom_size[g, :2] > 0):
        warnings.warn(f'plane {_geom_label(m, g)} has finite size {m.geom_size[g, :2]}; '
                      f'it is rendered as an infinite ground', stacklevel=2)
    as_ids = lambda x: np.asarray(x, np.int32)
    return cls(**{k: as_ids(v) for k, v in groups.items()})

  @property
  def num_geoms(self) -> int:
    return sum(x.size for x in (self.sphere, self.ellipsoid, self.capsule, self.box, self.plane))

  def gather(self, geom_xpos: jax.Array, geom_xmat: jax.Array,
             geom_size: jax.Array) -> Primitives:
    """One world's `Primitives` (jit-able; vmap it for a batch of worlds).

    Args:
      geom_xpos: (ngeom, 3) world positions, metres (mjx `Data.geom_xpos`).
      geom_xmat: (ngeom, 9) or (ngeom, 3, 3) local-to-world rotations.
      geom_size: (ngeom, 3) sizes, metres (possibly per-world randomised).
    """
    f32 = jnp.float32
    xpos = jnp.asarray(geom_xpos, f32)
    xmat = jnp.asarray(geom_xmat, f32).reshape(xpos.shape[0], 3, 3)
    size = jnp.asarray(geom_size, f32)
    s, e, c, b = self.sphere, self.ellipsoid, self.capsule, self.box
    ground_z = xpos[self.plane[0], 2] if self.plane.size else jnp.asarray(NO_GROUND_Z, f32)
    return Primitives(
        sphere_pos=xpos[s], sphere_radius=size[s, 0],
        ellipsoid_pos=xpos[e], ellipsoid_mat=xmat[e], ellipsoid_radii=size[e],
        capsule_pos=xpos[c], capsule_mat=xmat[c], capsule_radius=size[c, 0],
        capsule_half_length=size[c, 1],
        box_pos=xpos[b], box_mat=xmat[b], box_half=size[b],
        ground_z=ground_z)
