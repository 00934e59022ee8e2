"""World-frame geometry of the renderable geoms, grouped by primitive type."""

from __future__ import annotations

import jax.numpy as jnp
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
