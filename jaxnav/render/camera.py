"""The drone's depth camera in a batched environment: what it sees of each world, and `observe`."""

from __future__ import annotations

import sys
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import distributed
from jaxnav.errors import DataError
from jaxnav.numerics import full_precision
from jaxnav.render import noise, raycast, ring
from jaxnav.scene.geometry import GeomGroups


NOISE_STREAM = 0x5E   # the sensor's noise: a stream of its own beside the state's bird noise
RING_STREAM = 1       # ... and within it the ring's, apart from the camera's


class Observation(NamedTuple):
  depth_m: jnp.ndarray        # (H, W) z-depth, 0 = no return
  victim: jnp.ndarray         # (4,) heading-frame vector to the victim (m) and its distance
  cam_pos: jnp.ndarray        # (3,)
  cam_mat: jnp.ndarray        # (3, 3) camera-to-world
  overflow: jnp.ndarray       # (4,) int32 in-view geoms the frame dropped, per type
                              # (sphere, ellipsoid, capsule, box): camera.candidates too small
  ring: jnp.ndarray | None = None   # (D,) the ring's clearance in its headings (m;
                                    # render/ring.py), or None: no ring
  ring_overflow: jnp.ndarray | None = None   # (4,) int32 the most any ring view dropped, per
                                             # type: camera.ring_candidates too small


def spec_of(camera_cfg) -> raycast.CameraSpec:
  """The static `CameraSpec` of a `camera` config section."""
  return raycast.CameraSpec(width=camera_cfg.width, height=camera_cfg.height,
                            fovy_deg=camera_cfg.fovy_deg, max_range_m=camera_cfg.max_range_m,
                            candidates=tuple(camera_cfg.candidates))


class Camera:
  """The `depth` camera of an `Env`'s drone: its spec and the geoms it renders (the ground,
  the obstacles, the birds and the victim), and the ring of range cameras around it where
  `camera.ring_pixels > 0` (`ring`: its `RingSpec`, else None). Built once on the host;
  `observe` is pure.

  sensor: a `sensor` config section whose model corrupts every frame, the ring's views too
  (render/noise.py, over the ring's range; its noise is a function of the state, so flights
  stay reproducible); None: the ideal depth."""

  def __init__(self, env, sensor=None):
    self.env = env
    self.spec = spec_of(env.cfg.camera)
    self.ring = ring.spec_of(env.cfg.camera,   # the rules' tube: the drone and its margin
                             env.cfg.sim.collision_radius_m + env.cfg.expert.free_margin_m)
    self.sensor = sensor if sensor is not None and sensor.model != "none" else None
    ids = np.concatenate([[env.ground_geom], env.obstacle_geoms, env.bird_geoms, [env.victim_geom]])
    self.groups = GeomGroups.from_model(env.mj_model, ids)

  @full_precision
  def observe(self, model, state) -> Observation:
    """What the drone senses in this state: the depth frame, the victim vector, the camera
    pose, and the ring's clearance where it has one (its views' dropped geoms count in
    `ring_overflow`, the camera's in `overflow`: each has its own candidate budget)."""
    data = state.data
    prims = self.groups.gather(data.geom_xpos, data.geom_xmat, model.geom_size)
    cam_pos = data.cam_xpos[self.env.camera_id]
    cam_mat = data.cam_xmat[self.env.camera_id].reshape(3, 3)
    depth, overflow = raycast.render_depth(prims, cam_pos, cam_mat, self.spec,
                                           return_overflow=True)
    corrupt_ring = None
    if self.sensor is not None:
      key = jax.random.fold_in(jax.random.fold_in(state.key, state.step), NOISE_STREAM)
      depth = noise.corrupt(key, depth, self.sensor, self.spec.max_range_m)
      corrupt_ring = lambda views: noise.corrupt(jax.random.fold_in(key, RING_STREAM), views,
                                                 self.sensor, self.ring.range_m)
    clear = dropped = None
    if self.ring is not None:
      clear, dropped = ring.observe(self.ring, prims, cam_pos, cam_mat, data.qpos[:3],
                                    data.qpos[3:7], corrupt_ring)
    return Observation(depth, self.env.victim_vector(state), cam_pos, cam_mat, overflow, clear,
                       dropped)


MAX_OVERFLOW_SHARE = 0.01   # frames that may drop in-view geometry before a recording fails


def overflow_summary(counts: np.ndarray, candidates, budget: str = "candidates") -> dict:
  """What frames' overflow counts (N, 4) say: the share of frames that dropped in-view geometry,
  the most dropped per type, and the candidates that would have kept them all, for the
  `camera.<budget>` field whose lists dropped them."""
  counts = np.asarray(counts).reshape(-1, 4)
  worst = counts.max(0) if counts.size else np.zeros(4, np.int64)
  cand = np.asarray(candidates, np.int64)
  return dict(share=float(np.mean(counts.sum(1) > 0)) if counts.size else 0.0,
              max_dropped=worst.tolist(), field=f"camera.{budget}", candidates=cand.tolist(),
              suggested=[int(c + w + (w > 0) * max(2, w // 4)) for c, w in zip(cand, worst)])


def check_overflow(summary: dict, what: str) -> str | None:
  """None when no frame of `what` dropped in-view geometry; else the warning to print, naming
  the candidates field that was short. Raises DataError when more than MAX_OVERFLOW_SHARE of
  its frames did."""
  if not summary["share"]:
    return None
  field = summary["field"]
  view = "ring's views" if field == f"camera.{RING_BUDGET}" else "camera"
  message = (f"{100 * summary['share']:.2f}% of the frames of {what} dropped in-view geometry "
             f"(at most {summary['max_dropped']} geoms per type: sphere, ellipsoid, capsule, box) "
             f"because {field} = {tuple(summary['candidates'])} is too small for the {view} in "
             f"this scene; pass --config.{field}=\"{tuple(summary['suggested'])}\"")
  if summary["share"] > MAX_OVERFLOW_SHARE:
    raise DataError(message)
  return message


RING_BUDGET = "ring_candidates"


def overflow_fields(camera_cfg) -> dict[str, str]:
  """The overflow counts a recording of this camera holds, by their field in a dataset's
  frames and a flight's outcomes: the `camera` config field of their budget. The ring's
  only where the camera has one."""
  return {"render_overflow": "candidates",
          **({"ring_overflow": RING_BUDGET} if camera_cfg.ring_pixels else {})}


def check_recording(counts: dict, camera_cfg, what: str, warn: bool = True) -> dict:
  """{field: `overflow_summary`} of a recording's overflow counts `counts` ({field: (..., 4)},
  the fields of `overflow_fields`, e.g. a dataset's frames or a flight's outcomes):
  DataError when too many of the frames of `what` dropped in-view geometry by either budget
  (`check_overflow`); with `warn`, a warning on stderr when a few did (by process 0 of a
  job)."""
  out = {}
  for name, budget in overflow_fields(camera_cfg).items():
    out[name] = overflow_summary(counts[name], camera_cfg[budget], budget)
    warning = check_overflow(out[name], what)
    if warn and warning and distributed.is_writer():
      print(f"warning: {warning}", file=sys.stderr)
  return out
