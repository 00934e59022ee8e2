"""The drone's ring of range cameras (`render.ring`) against rays cast in NumPy, and a drone
that records it, and a model and the rules that fly by it."""

import types

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest
from conftest import spheres, tiny_config

from jaxnav import models
from jaxnav.data import dataset, episodes
from jaxnav.data.generate import generate
from jaxnav.errors import DataError, ExportError, FramesError
from jaxnav.infer import export, predict
from jaxnav.render import noise, raycast, ring
from jaxnav.render.camera import Camera
from jaxnav.rollout import flights, policies, video
from jaxnav.sim.env import Env
from jaxnav.training import checkpoint, splits
from jaxnav.training import state as tstate

SPEC = ring.RingSpec(view=raycast.CameraSpec(width=16, height=16, fovy_deg=90.0, max_range_m=5.0,
                                             candidates=(4, 1, 1, 1)),
                     radius_m=0.75, range_m=5.0)


def level_camera(yaw: float) -> np.ndarray:
  """Camera-to-world rotation of a level camera looking along world yaw (MuJoCo: -z ahead,
  +y up)."""
  ahead = np.array([np.cos(yaw), np.sin(yaw), 0.0])
  right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
  return np.stack([right, [0.0, 0.0, 1.0], -ahead], axis=1).astype(np.float32)


def numpy_ring(centres, radius, pos, yaw, cam_mat, directions=4):
  """The ring's clearance of spheres above the ground z = 0 in `directions` headings, cast ray
  by ray in float64."""
  rays = raycast.ray_directions(SPEC.view).astype(np.float64)            # camera frame
  out = np.full(directions, SPEC.range_m)
  c, s = np.cos(yaw), np.sin(yaw)
  for turn in ring.turns().astype(np.float64):
    for ray in rays:
      d = turn @ cam_mat @ ray
      hits = [-pos[2] / d[2]] if d[2] < 0 else []                       # the ground
      for centre in centres:
        oc = pos - centre
        b, q = oc @ d, oc @ oc - radius ** 2
        if b * b - q >= 0 and -b - np.sqrt(b * b - q) > 0:
          hits.append(-b - np.sqrt(b * b - q))
      if not hits or min(hits) * -ray[2] > SPEC.view.max_range_m:        # z-depth beyond range
        continue
      rel = min(hits) * d
      x, y = c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]
      for k in range(directions):
        b_ = 2 * np.pi * k / directions
        along, across = np.cos(b_) * x + np.sin(b_) * y, -np.sin(b_) * x + np.cos(b_) * y
        if 0 < along < SPEC.range_m and across ** 2 + rel[2] ** 2 < SPEC.radius_m ** 2:
          out[k] = min(out[k], along)
  return out


@pytest.mark.parametrize("yaw", [0.0, 0.6, -2.2])
def test_the_ring_finds_the_nearest_surface_in_each_headings_tube(yaw):
  # in the heading frame: a sphere 2 m behind, one 3 m to the left, one to the right but
  # 1.5 m above the tube, nothing ahead; the drone yawed by `yaw` at (1, -2, 2)
  pos = np.array([1.0, -2.0, 2.0], np.float32)
  c, s = np.cos(yaw), np.sin(yaw)
  heading = np.array([[-2.0, 0.0, 0.0], [0.0, 3.0, 0.0], [0.0, -2.5, 1.5]])
  world = (pos + heading @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])).astype(np.float32)
  quat = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)], np.float32)
  cam_mat = level_camera(yaw)
  clear, dropped = jax.jit(lambda p: ring.observe(SPEC, p, pos, cam_mat, pos, quat))(
      spheres(world, 0.3))
  ref = numpy_ring(world.astype(np.float64), 0.3, pos.astype(np.float64), yaw,
                   cam_mat.astype(np.float64))
  np.testing.assert_allclose(np.asarray(clear), ref, atol=1e-4)
  # ahead and right: nothing in the tube; left and behind: a little beyond the surfaces
  # (2.7 m and 1.7 m), where the rays nearest the axis meet them
  assert ref[0] == ref[3] == 5.0 and 2.7 < ref[1] < 2.9 and 1.7 < ref[2] < 1.8, ref
  np.testing.assert_array_equal(np.asarray(dropped), 0)


def test_a_ring_seen_through_a_sensor_model_loses_returns_and_errs_by_its_noise():
  pos = np.array([0.0, 0.0, 2.0], np.float32)
  quat = np.array([1.0, 0, 0, 0], np.float32)
  world = pos + np.array([[-2.0, 0.0, 0.0], [0.0, 3.0, 0.0]], np.float32)
  see = jax.jit(lambda p, corrupt: ring.observe(SPEC, p, pos, level_camera(0.0), pos, quat,
                                                corrupt)[0], static_argnums=1)
  ideal = np.asarray(see(spheres(world, 0.3), None))
  lost = np.asarray(see(spheres(world, 0.3), jnp.zeros_like))      # no return: nothing seen
  np.testing.assert_array_equal(lost, SPEC.range_m)
  tof = ml_collections.ConfigDict(dict(model="tof", std_at_1m_m=0.02, quantum_at_1m_m=0.0,
                                       edge_jump_m=0.5, edge_dropout=0.0, far_dropout=0.0))
  noisy = np.asarray(see(spheres(world, 0.3), lambda d: noise.corrupt(jax.random.key(0), d, tof,
                                                                       SPEC.range_m)))
  assert not np.array_equal(noisy, ideal) and np.allclose(noisy, ideal, atol=0.25), (noisy, ideal)


def test_a_ring_of_eight_headings_sees_between_the_four():
  """camera.ring_directions = 8: the clearance also every 45 degrees, against the rays cast
  in NumPy; its forward, left, backward and right are the four-heading ring's (what the
  rules read), and a sphere 2 m ahead-left that those four tubes miss is seen between them."""
  yaw, pos = 0.4, np.array([0.0, 0.0, 2.0], np.float32)
  c, s = np.cos(yaw), np.sin(yaw)
  diagonal = 2.0 * np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0])
  heading = np.array([diagonal, [0.0, 3.0, 0.0]])
  world = (pos + heading @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])).astype(np.float32)
  quat = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)], np.float32)
  cam_mat = level_camera(yaw)
  eight = SPEC._replace(directions=8)
  got = {spec.directions: np.asarray(jax.jit(lambda p: ring.observe(spec, p, pos, cam_mat, pos,
                                                                     quat)[0])(spheres(world, 0.3)))
         for spec in (SPEC, eight)}
  ref = numpy_ring(world.astype(np.float64), 0.3, pos.astype(np.float64), yaw,
                   cam_mat.astype(np.float64), directions=8)
  np.testing.assert_allclose(got[8], ref, atol=1e-4)
  np.testing.assert_array_equal(np.asarray(ring.cardinal(got[8])), got[4])
  assert got[4][0] == 5.0 and 1.6 < got[8][1] < 1.8, got     # ahead: clear; ahead-left: 1.7 m


def test_the_views_look_forward_left_back_and_right_of_the_camera():
  for yaw in (0.0, 1.0):
    for k, mat in enumerate(ring.turns()):
      look = -(mat @ level_camera(yaw))[:, 2]                           # a MuJoCo camera's -z
      a = yaw + k * np.pi / 2
      np.testing.assert_allclose(look, [np.cos(a), np.sin(a), 0], atol=1e-6)


def test_a_view_that_drops_geometry_says_so():
  tight = SPEC._replace(view=raycast.CameraSpec(width=8, height=8, fovy_deg=90.0, max_range_m=5.0,
                                                candidates=(1, 1, 1, 1)))
  pos = np.zeros(3, np.float32) + [0, 0, 2]
  quat = np.array([1, 0, 0, 0], np.float32)
  behind = pos + np.array([[-2.0, 0.3, 0.0], [-2.5, -0.3, 0.0], [-3.0, 0.0, 0.5]])
  _, dropped = ring.observe(tight, spheres(behind, 0.2), pos, level_camera(0.0), pos, quat)
  assert int(dropped[0]) == 2                      # three spheres in the back view, one kept


def test_a_memory_and_the_ring_give_the_nearer_clearance_each_way():
  remembered = jnp.asarray([[1.0, 5.0, 2.0, 5.0, 0.5, 5.0, 4.0, 5.0]])
  clear = jnp.asarray([[3.0, 1.0, 0.2, 2.0]])
  np.testing.assert_array_equal(np.asarray(ring.nearer(remembered, clear)),
                                np.float32([[1.0, 5.0, 1.0, 5.0, 0.2, 5.0, 2.0, 5.0]]))
  np.testing.assert_array_equal(np.asarray(ring.nearer(remembered[:, ::2], clear)),
                                np.float32([[1.0, 1.0, 0.2, 2.0]]))
  assert ring.nearer(None, clear) is clear and ring.nearer(remembered, None) is remembered
  assert ring.nearer(None, None) is None


def test_the_veto_keeps_a_pilot_from_moving_toward_near_scenery():
  cfg = tiny_config()
  env = types.SimpleNamespace(actions=np.float32([[0, 0, 0, 0], [3, 0, 0, 0], [-3, 0, 0, 0],
                                                  [0, 3, 0, 0], [0, -3, 0, 0], [0, 0, 1, 0],
                                                  [0, 0, 0, 1]]))   # all the veto reads
  np.testing.assert_array_equal(policies.action_headings(env.actions), [-1, 0, 2, 1, 3, -1, -1])
  veto = policies.clearance_veto(cfg.expert.backoff_m)
  clear = jnp.asarray([5.0, 0.5, 1.1, 1.3])                      # left and behind: too near
  _, got = veto.bonus(veto.init(), env, None, None, jnp.int32(-1), clear)
  np.testing.assert_array_equal(got, [0, 0, -policies.VETO_NATS, -policies.VETO_NATS, 0, 0, 0])
  np.testing.assert_array_equal(veto.bonus((), env, None, None, jnp.int32(-1), None)[1], 0)
  ones = policies.stateless_prior(lambda env, state, obs, flown, clear=None: jnp.ones(7))
  both = policies.summed(veto, None, ones)
  carry, summed = both.bonus(both.init(), env, None, None, jnp.int32(-1), clear)
  np.testing.assert_array_equal(summed, got + 1)
  assert carry == ((), ())
  assert policies.summed(None, None) is None


def test_a_stalled_prior_gives_its_bonus_only_where_the_drone_makes_no_headway():
  counted = policies.Prior(init=lambda: jnp.int32(0),   # its own carry goes on every step
                           bonus=lambda n, *args: (n + 1, jnp.ones(3)))
  stalled = policies.when_stalled(counted, window_steps=3, progress_m=1.0)
  carry = stalled.init()
  # closing in, then hardly (stalled from the fifth step), then the next victim far off
  distances = [10.0, 9.5, 9.0, 8.9, 8.8, 8.7, 20.0, 19.9, 19.8, 19.7]
  gates = []
  for d in distances:
    obs = types.SimpleNamespace(victim=jnp.float32([d, 0, 0, d]))
    carry, bonus = stalled.bonus(carry, None, None, obs, jnp.int32(-1), None)
    gates.append(float(bonus[0]))
  assert gates == [0, 0, 0, 0, 1, 1, 0, 0, 0, 1]
  assert int(carry[1]) == len(distances)
  with pytest.raises(ValueError, match="window_steps"):
    policies.when_stalled(counted, 0, 1.0)


def test_the_video_draws_each_heading_out_to_its_clearance():
  line = video.ring_rays(np.array([1.0, 1.0]), np.pi / 2, np.array([1.0, 2.0, 3.0, 4.0]))
  assert line.shape == (12, 2)
  np.testing.assert_allclose(line[0::3], np.ones((4, 2)))            # every ray from the drone
  # facing +y: forward, then left (-x), backward (-y) and right (+x), counterclockwise
  np.testing.assert_allclose(line[1::3], [[1, 2], [-1, 1], [1, -2], [5, 1]], atol=1e-12)
  assert np.isnan(line[2::3]).all()                                  # apart, not joined


@pytest.mark.slow
def test_a_drone_with_a_ring_records_it_and_its_model_and_rules_fly_by_it(tmp_path, tiny_dataset):
  cfg = tiny_config()
  cfg.camera.ring_pixels, cfg.camera.ring_range_m, cfg.camera.ring_directions = 8, 4.0, 8
  man = generate(cfg, tmp_path / "dataset", progress=False)
  assert man["camera"]["ring_pixels"] == 8 and man["camera"]["ring_directions"] == 8
  frames = dataset.load_split(tmp_path / "dataset", "train")
  assert frames["ring"].shape == (frames["label"].shape[0], 8)
  assert frames["ring"].dtype == np.float32
  assert np.all((frames["ring"] > 0) & (frames["ring"] <= 4.0)) and np.any(frames["ring"] < 4.0)
  # the ring's views count what they dropped apart from the camera, against their own budget
  assert frames["ring_overflow"].shape == (frames["label"].shape[0], 4)
  assert not frames["ring_overflow"].any() and not frames["render_overflow"].any()
  assert man["ring_overflow"]["field"] == "camera.ring_candidates"
  assert man["ring_overflow"]["candidates"] == list(cfg.camera.ring_candidates)
  assert man["render_overflow"]["field"] == "camera.candidates"
  # a flight sees the ring the recording stored: the first frame of a train episode again
  env = Env(cfg)
  camera = Camera(env)
  _, mj_model, state, _ = jax.jit(lambda e: episodes.init_world(env, cfg.seed, e))(
      jnp.int32(frames["episode"][0]))
  assert frames["step"][0] == 0
  seen = jax.jit(camera.observe)(mj_model, state)
  np.testing.assert_allclose(np.asarray(seen.ring), frames["ring"][0], atol=1e-5)
  np.testing.assert_array_equal(np.asarray(seen.ring_overflow), frames["ring_overflow"][0])
  # a camera with a sensor model reports the ring's views through it too, the same each time
  stereo = jax.jit(Camera(env, cfg.sensor).observe)
  noisy = np.asarray(stereo(mj_model, state).ring)
  assert not np.array_equal(noisy, np.asarray(seen.ring))
  np.testing.assert_array_equal(noisy, np.asarray(stereo(mj_model, state).ring))
  # the model reads it (set from the dataset), and trains on the clearance the frames stored
  run_cfg = splits.with_dataset(cfg, man)
  assert run_cfg.model.ring == 8
  train = splits.load_splits(run_cfg, tmp_path / "dataset", man["action_names"],
                             splits=("train",), noisy_train=False)["train"]
  np.testing.assert_array_equal(np.asarray(train.data["clearance"]), frames["ring"])
  # ... and flies by it, over the rules that read its four headings
  model = models.build_model(run_cfg.model)
  params = tstate.init_params(model, cfg.train.seq_len, 32, 32, seed=0)
  ids = np.unique(frames["episode"])[:3]
  guard = policies.clearance_veto(cfg.expert.backoff_m)
  prior = policies.summed(policies.rules_prior(4.0), guard)
  flown = flights.fly(env, ids, [0.0], 3, progress=False, policy=policies.learned_policy(
      model, params, cfg.train.seq_len, camera, prior))[0]
  assert flown["action"].shape == (3, cfg.data.steps_per_episode)
  # ... and its video draws the ring's clearance about the drone
  movie = video.flight_video(env, camera, int(ids[0]), flown["action"][0], flown["collision"][0],
                             flown["pos"][0], "flew", tmp_path / "flight.mp4")
  assert movie.stat().st_size > 1000
  # no frames folder or exported function holds the ring
  checkpoint.write_run_files(tmp_path, run_cfg, man["action_names"])
  ck = checkpoint.Checkpointer(tmp_path)
  ck.save_best(params, dict(step=1, epoch=1))
  ck.close()
  with pytest.raises(FramesError, match="ring of range cameras"):
    predict.predict_folder(tmp_path, tmp_path / "none", tmp_path / "out")
  with pytest.raises(ExportError, match="ring of range cameras"):
    export.export_workdir(tmp_path, tmp_path / "exported")
  # a model that reads the ring refuses frames recorded without it
  with pytest.raises(DataError, match="no ring clearance"):
    splits.load_splits(run_cfg, tiny_dataset, man["action_names"], splits=("train",))
