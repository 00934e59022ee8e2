"""The rule-based pilot (jaxnav/expert/rules.py): closed-form depth frames give the
manoeuvre its rules name, and `jaxnav.fly` flies it beside the model and the expert."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import init_world
from jaxnav.data import recorder
from jaxnav.expert import pilot, rules
from jaxnav.render import raycast
from jaxnav.render.camera import Camera, spec_of
from jaxnav.rollout import flights, policies
from jaxnav.sim import config as sim_config
from jaxnav import transforms as tf
from jaxnav.sim.env import Env


@pytest.fixture(scope="module")
def view(tiny_cfg):
  """The tiny config's env, a drone at rest after reset, and what its camera sees."""
  env = Env(tiny_cfg)
  camera = Camera(env)
  _, model, state, _ = init_world(env)
  obs = jax.jit(camera.observe)(model, state)
  names = sim_config.action_names(tiny_cfg.sim)
  want = jax.jit(lambda obs, prev: pilot.nearest_action(
      np.asarray(env.actions), rules.command(env, obs, state.data.qpos[:3],
                                             state.data.qpos[3:7], prev)))
  return env, state, obs, names, want, camera


def frame_of(env, state, obs, inside):
  """A z-depth frame (m) whose pixels see a point of the heading frame where
  `inside(x, y, z)` holds at the z-depth the camera has for it; elsewhere no return."""
  spec = spec_of(env.cfg.camera)
  rays = raycast.ray_directions(spec)                              # camera frame, (N, 3)
  world_dirs = np.asarray(rays) @ np.asarray(obs.cam_mat).T
  z_axis = -np.asarray(obs.cam_mat)[:, 2]                          # optical axis in the world
  yaw = float(tf.quat_yaw(state.data.qpos[3:7]))
  c, s = np.cos(yaw), np.sin(yaw)
  depth = np.zeros(rays.shape[0], np.float32)
  for t in np.linspace(0.3, 12.0, 600):                               # march every ray outward
    p = np.asarray(obs.cam_pos) + t * world_dirs - np.asarray(state.data.qpos[:3])
    x, y, z = c * p[:, 0] + s * p[:, 1], -s * p[:, 0] + c * p[:, 1], p[:, 2]
    hit = (depth == 0) & inside(x, y, z)
    depth[hit] = (t * world_dirs @ z_axis)[hit]
  return depth.reshape(spec.height, spec.width)


def victim_at(bearing_deg: float, dist: float = 10.0) -> jnp.ndarray:
  """A victim vector `dist` m away at this bearing (left +), at the inspection height."""
  b = np.radians(bearing_deg)
  return jnp.array([dist * np.cos(b), dist * np.sin(b), -2.0, np.hypot(dist, 2.0)], jnp.float32)


def chosen(view, depth, bearing_deg, prev="hover"):
  env, state, obs, names, want, _ = view
  table = np.asarray(env.actions)
  o = obs._replace(depth_m=jnp.asarray(depth), victim=victim_at(bearing_deg))
  return names[int(want(o, jnp.asarray(table[names.index(prev)])))]


def test_open_view_flies_toward_the_victim(view):
  env, state, obs, _, _, camera = view
  empty = np.zeros((camera.spec.height, camera.spec.width), np.float32)
  assert chosen(view, empty, 0.0) == "forward"
  assert chosen(view, empty, 90.0) == "yaw_left"
  assert chosen(view, empty, -90.0) == "yaw_right"
  assert chosen(view, empty, 10.0) == "forward"                    # inside the turn band
  assert chosen(view, empty, 10.0, prev="yaw_left") == "yaw_left"  # hysteresis: keeps turning


def test_blocked_ahead_backs_off_detours_or_turns(view):
  env, state, obs, _, _, _ = view
  near_wall = frame_of(env, state, obs, lambda x, y, z: x > 1.0)
  assert chosen(view, near_wall, 0.0) == "backward"                # closer than backoff_m
  post = frame_of(env, state, obs, lambda x, y, z: (x > 2.5) & (x < 3.0) & (np.abs(y) < 0.5)
                  & (np.abs(z) < 0.5))
  assert chosen(view, post, 5.0) == "left"                         # the nearer gap, on the victim's side
  assert chosen(view, post, -5.0) == "right"
  assert chosen(view, post, -5.0, prev="left") == "left"           # a detour flown goes on
  # a wall across the whole view: beyond its edges the camera sees nothing, which the rules
  # (like the expert's camera tests) take as open, so they strafe along it
  far_wall = frame_of(env, state, obs, lambda x, y, z: x > 2.5)
  assert chosen(view, far_wall, 5.0) == "left"
  assert chosen(view, far_wall, -5.0) == "right"


def test_tubes_find_the_nearest_point_inside_each_against_numpy(view):
  """`rules.tubes` against a per-tube NumPy loop in float64, on points kept 1 mm or more off
  every tube's surface (where float32 and float64 may round either way)."""
  env = view[0]
  radius = env.cfg.expert.free_margin_m + env.cfg.sim.collision_radius_m
  lateral = np.array([0.0, 0.25, -0.25, 0.5, -1.0, 0.0, 0.0])
  heights = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.5, -0.75])
  pts = np.random.default_rng(0).uniform([-1.0, -2.0, -1.5], [7.0, 2.0, 1.5], (4000, 3))
  d = np.sqrt((pts[None, :, 1] - lateral[:, None]) ** 2 + (pts[None, :, 2] - heights[:, None]) ** 2)
  pts = pts[np.all(np.abs(d - radius) > 1e-3, axis=0)]
  seen = np.arange(len(pts)) % 5 != 0                                # some pixels without a return
  want = np.full(len(lateral), np.inf)
  for k, (y0, z0) in enumerate(zip(lateral, heights)):
    for (x, y, z), ok in zip(pts, seen):
      if ok and 0.0 < x < 5.0 and (y - y0) ** 2 + (z - z0) ** 2 < radius ** 2:
        want[k] = min(want[k], x)
  got = rules.tubes(env, jnp.asarray(pts, jnp.float32), jnp.asarray(seen), lateral, heights, 5.0)
  np.testing.assert_allclose(np.asarray(got), want, rtol=1e-6)
  assert np.isfinite(want).sum() >= 5                                # the tubes find points


def fly_rules(view, record=None):
  """The rules' flights of episodes 0 and 1 (`jaxnav.fly`'s flight function, their own frames)."""
  env, camera = view[0], view[5]
  return flights.fly(env, np.arange(2), [0.0], 2, False, policy=policies.rules_policy(camera),
                     record=record)[0]


@pytest.fixture(scope="module")
def rules_flights(view):
  return fly_rules(view)


@pytest.mark.slow
def test_the_rules_fly_deterministically_and_decide(view, rules_flights):
  """Several different actions, the same ones every time; recording more of each step's
  state (`record`) changes nothing of the flights."""
  a = rules_flights
  b = fly_rules(view, record=lambda state: dict(where=state.data.qpos[:3], birds=state.birds.pos))
  np.testing.assert_array_equal(a["action"], b["action"])
  np.testing.assert_array_equal(a["pos"], b["where"])
  assert b["birds"].shape == a["action"].shape + (view[0].layout.num_birds, 3)
  assert len(np.unique(a["action"])) > 1
  for name in ("render_overflow", "ring_overflow"):   # the camera's drops, and a ring's (none)
    assert a[name].shape == a["action"].shape + (4,) and not a[name].any()


@pytest.mark.slow
def test_flights_whose_camera_drops_geometry_fail_naming_the_candidates(tiny_cfg):
  """A flight renders what its pilot sees and counts the in-view geoms the camera's candidate
  lists dropped: too many frames that dropped any fail the flights, naming the fix."""
  from jaxnav import config as jconfig
  from jaxnav.errors import DataError
  env = Env(jconfig.override(tiny_cfg, {"camera.candidates": (1, 1, 1, 1)}))
  with pytest.raises(DataError, match=r"rules flights of episodes 0-0 dropped in-view geometry.*"
                                      r"--config.camera.candidates="):
    flights.fly(env, np.arange(1), [0.0], 1, False, policy=policies.rules_policy(Camera(env)),
                desc="rules flights")


@pytest.mark.slow
def test_the_rules_on_stored_frames_are_what_they_flew(view, tiny_cfg, rules_flights):
  """`label_frames` (the windowed score in `jaxnav.evaluate`) on the frames of a rules flight
  replayed from its seed gives back the actions flown, from the mm-rounded stored depth."""
  env, camera = view[0], view[5]
  flown = rules_flights["action"][0]
  replay = jax.jit(lambda a: recorder.replay(env, camera, tiny_cfg.seed, 0, a))
  frames = {k: np.asarray(v) for k, v in replay(jnp.asarray(flown)).items()}
  prev = np.concatenate([[-1], flown[:-1]]).astype(np.int32)
  np.testing.assert_array_equal(rules.label_frames(env, frames, prev, batch=16), flown)


@pytest.mark.slow
def test_a_model_over_a_strong_rules_prior_flies_the_rules(view, tiny_cfg, rules_flights):
  """`rules_prior` adds its weight to the rules' action on the model's own frame, given the
  action it flew last: far above the model's logit spread, the model flies exactly the
  rules' flights (the same frames, the same hysteresis)."""
  from jaxnav import models
  from jaxnav.training import state as tstate
  env, camera = view[0], view[5]
  model = models.build_model(tiny_cfg.model)
  t = tiny_cfg.train.seq_len
  params = tstate.init_params(model, t, tiny_cfg.camera.height, tiny_cfg.camera.width, seed=0)
  over = policies.learned_policy(model, params, t, camera, policies.rules_prior(1e3))
  flown = flights.fly(env, np.arange(2), [0.0], 2, False, policy=over)[0]
  np.testing.assert_array_equal(flown["action"], rules_flights["action"])
