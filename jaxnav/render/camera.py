"""The drone's depth camera in a batched environment: what it sees of each world, and `observe`."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.numerics import full_precision
from jaxnav.render import noise, raycast
from jaxnav.scene.geometry import GeomGroups


NOISE_STREAM = 0x5E   # the sensor's noise: a stream of its own beside the state's bird noise


class Observation(NamedTuple):
  depth_m: jnp.ndarray        # (H, W) z-depth, 0 = no return
  victim: jnp.ndarray         # (4,) heading-frame vector to the victim (m) and its distance
  cam_pos: jnp.ndarray        # (3,)
  cam_mat: jnp.ndarray        # (3, 3) camera-to-world


def spec_of(camera_cfg) -> raycast.CameraSpec:
  """The static `CameraSpec` of a `camera` config section."""
  return raycast.CameraSpec(width=camera_cfg.width, height=camera_cfg.height,
                            fovy_deg=camera_cfg.fovy_deg, max_range_m=camera_cfg.max_range_m,
                            candidates=tuple(camera_cfg.candidates))


class Camera:
  """The `depth` camera of an `Env`'s drone: its spec and the geoms it renders (the ground,
  the obstacles, the birds and the victim). Built once on the host; `observe` is pure.

  sensor: a `sensor` config section whose model corrupts every frame (render/noise.py; its
  noise is a function of the state, so flights stay reproducible); None: the ideal depth."""

  def __init__(self, env, sensor=None):
    self.env = env
    self.spec = spec_of(env.cfg.camera)
    self.sensor = sensor if sensor is not None and sensor.model != "none" else None
    ids = np.concatenate([[env.ground_geom], env.obstacle_geoms, env.bird_geoms, [env.victim_geom]])
    self.groups = GeomGroups.from_model(env.mj_model, ids)

  @full_precision
  def observe(self, model, state) -> Observation:
    """What the drone senses in this state: the depth frame, the victim vector, the camera pose."""
    data = state.data
    prims = self.groups.gather(data.geom_xpos, data.geom_xmat, model.geom_size)
    cam_pos = data.cam_xpos[self.env.camera_id]
    cam_mat = data.cam_xmat[self.env.camera_id].reshape(3, 3)
    depth = raycast.render_depth(prims, cam_pos, cam_mat, self.spec)
    if self.sensor is not None:
      key = jax.random.fold_in(jax.random.fold_in(state.key, state.step), NOISE_STREAM)
      depth = noise.corrupt(key, depth, self.sensor, self.spec.max_range_m)
    return Observation(depth, self.env.victim_vector(state), cam_pos, cam_mat)
