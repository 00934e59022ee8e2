"""Quadrotor and collision: controller tracks commands, clearance matches closed forms."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from conftest import init_world, tiny_config
from jaxnav.scene.geometry import Primitives
from jaxnav.scene import layout as L
from jaxnav.sim import mjcf
from jaxnav.sim import collision, control
from jaxnav.sim import config as sim_config
from jaxnav import transforms as tf


def _fly(cfg, command, seconds=2.5, yaw0=0.4):
  layout = L.SceneLayout.from_config(cfg.scene)
  model = mjx.put_model(mujoco.MjModel.from_xml_string(mjcf.build_mjcf(layout, cfg)))
  params = control.ControlParams.from_config(cfg.sim)
  data = mjx.make_data(model)
  q = tf.quat_from_axis_angle(jnp.array([0.0, 0.0, 1.0]), yaw0)
  data = data.replace(qpos=data.qpos.at[:3].set(jnp.array([0.0, 0.0, 2.0])).at[3:7].set(q))
  dt = cfg.sim.physics_dt_s

  def body(carry, _):
    d, yaw_ref = carry
    rotors = control.rotor_thrusts(params, d.qpos[3:7], d.qvel[:3], d.qvel[3:6], yaw_ref, command)
    d = mjx.step(model, d.replace(ctrl=rotors))
    return (d, yaw_ref + command[3] * dt), None

  (data, _), _ = jax.lax.scan(body, (data, jnp.float32(yaw0)), None, length=int(seconds / dt))
  return data


def test_controller_tracks_velocity_and_yaw_commands():
  cfg = tiny_config()
  table = jnp.asarray(sim_config.action_table(cfg.sim))
  names = sim_config.action_names(cfg.sim)
  fly = jax.jit(lambda c: _fly(cfg, c))
  for name in ("forward", "left", "up", "yaw_left", "hover"):
    cmd = table[names.index(name)]
    d = fly(cmd)
    yaw = float(tf.yaw_of(tf.quat_to_mat(d.qpos[3:7])))
    want_yaw = 0.4 + float(cmd[3]) * 2.5
    want_v = np.asarray(tf.rot_z(jnp.float32(want_yaw)) @ cmd[:3])
    np.testing.assert_allclose(np.asarray(d.qvel[:3]), want_v, atol=0.05, err_msg=name)
    assert abs(float(tf.wrap_angle(yaw - want_yaw))) < 0.05, name
    # in steady flight the odometry (heading frame) reads the command back: velocity, yaw rate
    odo = np.asarray(tf.heading_odometry(d.qpos[3:7], d.qvel[:3], d.qvel[3:6]))
    np.testing.assert_allclose(odo, [*cmd[:3], 0.0, 0.0, cmd[3]], atol=0.05, err_msg=name)
    if name in ("forward", "left", "yaw_left", "hover"):
      assert abs(float(d.qpos[2]) - 2.0) < 0.15, name  # holds altitude


def _prims(**kw):
  e3 = jnp.zeros((0, 3))
  base = dict(sphere_pos=e3, sphere_radius=jnp.zeros(0), ellipsoid_pos=e3,
              ellipsoid_mat=jnp.zeros((0, 3, 3)), ellipsoid_radii=e3, capsule_pos=e3,
              capsule_mat=jnp.zeros((0, 3, 3)), capsule_radius=jnp.zeros(0),
              capsule_half_length=jnp.zeros(0), box_pos=e3, box_mat=jnp.zeros((0, 3, 3)),
              box_half=e3, ground_z=jnp.float32(-100.0))
  base.update(kw)
  return Primitives(**base)


def test_clearance_closed_forms():
  eye = jnp.eye(3)[None]
  p = _prims(sphere_pos=jnp.array([[0.0, 0, 0]]), sphere_radius=jnp.array([1.0]))
  pts = jnp.array([[3.0, 0, 0], [0.5, 0, 0]])
  np.testing.assert_allclose(collision.obstacle_clearance(p, pts), [2.0, -0.5], atol=1e-6)
  p = _prims(box_pos=jnp.array([[0.0, 0, 0]]), box_mat=eye, box_half=jnp.array([[1.0, 2, 3]]))
  np.testing.assert_allclose(collision.obstacle_clearance(p, jnp.array([[2.0, 3, 0], [0, 0, 0]])),
                             [np.sqrt(2.0), -1.0], atol=1e-6)
  p = _prims(capsule_pos=jnp.array([[0.0, 0, 0]]), capsule_mat=eye, capsule_radius=jnp.array([0.5]),
             capsule_half_length=jnp.array([2.0]))
  np.testing.assert_allclose(collision.obstacle_clearance(p, jnp.array([[1.5, 0, 1], [0, 0, 4]])),
                             [1.0, 1.5], atol=1e-6)
  p = _prims(ellipsoid_pos=jnp.array([[0.0, 0, 0]]), ellipsoid_mat=eye,
             ellipsoid_radii=jnp.array([[1.0, 2, 3]]))
  d = collision.obstacle_clearance(p, jnp.array([[2.0, 0, 0], [0, 0, 3.5], [0, 0, 0]]))
  np.testing.assert_allclose(d[:2], [1.0, 0.5], atol=1e-5)
  assert d[2] < 0
  p = _prims(ground_z=jnp.float32(0.0))
  np.testing.assert_allclose(collision.obstacle_clearance(p, jnp.array([[5.0, 5, 1.25]])), [1.25])


def test_clearance_of_rotated_primitives_against_numpy():
  """Each primitive's signed distance, rotated and offset, against the same formulas in
  NumPy float64 with whole (N, M, 3) arrays."""
  rng = np.random.default_rng(0)
  m = 5
  q, _ = np.linalg.qr(rng.normal(size=(m, 3, 3)))                    # (M, 3, 3) rotations
  pos = rng.uniform(-3, 3, (m, 3))
  radii = rng.uniform(0.3, 1.5, (m, 3))
  half = rng.uniform(0.1, 2.0, m)
  pts = rng.uniform(-5, 5, (200, 3))
  w = pts[:, None] - pos[None]                                        # (N, M, 3)
  local = np.einsum("nmk,mkj->nmj", w, q)
  axis = q[:, :, 2]
  s = np.clip(np.sum(w * axis[None], -1), -half[None], half[None])
  capsule = np.linalg.norm(w - s[..., None] * axis[None], axis=-1) - radii[None, :, 0]
  qb = np.abs(local) - radii[None]
  box = np.linalg.norm(np.maximum(qb, 0), axis=-1) + np.minimum(qb.max(-1), 0)
  k0 = np.linalg.norm(local / radii[None], axis=-1)
  k1 = np.linalg.norm(local / radii[None] ** 2, axis=-1)
  ellipsoid = np.where(k0 < 1, (k0 - 1) * radii.min(-1)[None], k0 * (k0 - 1) / np.maximum(k1, 1e-9))
  sphere = np.linalg.norm(w, axis=-1) - radii[None, :, 0]
  f = lambda x: jnp.asarray(x, jnp.float32)
  got = dict(sphere=collision.sphere_distance(f(pts), f(pos), f(radii[:, 0])),
             capsule=collision.capsule_distance(f(pts), f(pos), f(q), f(radii[:, 0]), f(half)),
             box=collision.box_distance(f(pts), f(pos), f(q), f(radii)),
             ellipsoid=collision.ellipsoid_distance(f(pts), f(pos), f(q), f(radii)))
  for name, want in dict(sphere=sphere, capsule=capsule, box=box, ellipsoid=ellipsoid).items():
    np.testing.assert_allclose(np.asarray(got[name]), want.min(-1), atol=2e-5, err_msg=name)


def test_nearest_keeps_the_closest():
  pos = jnp.array([[10.0, 0, 0], [1.0, 0, 0], [5.0, 0, 0], [2.0, 0, 0]])
  p = _prims(sphere_pos=pos, sphere_radius=jnp.array([0.1, 0.1, 4.5, 0.1]))
  near = collision.nearest(p, jnp.zeros(3), (2, 0, 0, 0))
  got = sorted(np.asarray(near.sphere_pos[:, 0]).tolist())
  assert got == [1.0, 5.0]  # the big sphere at 5 m reaches to 0.5 m


def test_camera_perception_hides_what_the_camera_cannot_see():
  from jaxnav.expert import planner
  from jaxnav.sim.env import Env
  cfg = tiny_config()
  cfg.expert.perception = "camera"
  env = Env(cfg)
  _, _, state, _ = init_world(env)
  pos = state.data.qpos[:3]
  fwd = state.data.cam_xmat[env.camera_id].reshape(3, 3)[:, 2] * -1.0   # optical axis
  side = jnp.cross(fwd, jnp.array([0.0, 0.0, 1.0]))
  centres = jnp.stack([pos + 5 * fwd, pos - 5 * fwd, pos + 5 * side, pos + 0.3 * side])
  p = _prims(sphere_pos=centres, sphere_radius=jnp.full((4,), 0.2))
  seen, _ = planner.perceived(env, state, p)
  moved = np.asarray(jnp.linalg.norm(seen.sphere_pos - centres, axis=-1) > 1.0)
  assert moved.tolist() == [False, True, True, False]  # ahead and in the proximity bubble stay


@pytest.mark.slow
def test_bird_prediction_follows_the_noise_free_dynamics():
  """`birds.predict(turning=True)` is the mean path of `birds.step`: with zero noise the
  turn and climb rates only decay, and the stepped birds end where predicted (within 1 cm
  over 1 s); straight-on extrapolation is off by metres for a turning bird."""
  import math  # pylint: disable=import-outside-toplevel
  from ml_collections import ConfigDict  # pylint: disable=import-outside-toplevel
  from jaxnav.sim import birds as B  # pylint: disable=import-outside-toplevel
  scene = ConfigDict(dict(bird_turn_rate_dps=90.0, area_m=1e3, bird_height_m=(0.0, 100.0)))
  b = B.init(jnp.array([[0.0, 0.0, 5.0], [1.0, 2.0, 3.0], [4.0, 0.0, 2.0]]),
             jnp.array([0.3, -2.0, 1.0]), jnp.array([4.0, 2.0, 3.0]), jnp.full((3,), 0.2))
  b = b.replace(turn_rate=jnp.array([math.radians(150), -1.0, 0.0]), climb=jnp.array([0.5, -0.3, 0.0]))
  dt, times = 1e-3, np.array([0.2, 0.5, 1.0])
  stepped, x = [], b
  for i in range(1, 1001):
    x = B.step(x, jnp.zeros((3, 2)), dt, scene)
    if np.any(np.isclose(i * dt, times)):
      stepped.append(np.asarray(x.pos))
  stepped = np.stack(stepped)
  turning = np.asarray(B.predict(b, jnp.asarray(times)))
  straight = np.asarray(B.predict(b, jnp.asarray(times), turning=False))
  np.testing.assert_allclose(turning, stepped, atol=0.01)
  np.testing.assert_allclose(straight, np.asarray(b.pos)[None] + times[:, None, None] * np.asarray(b.velocity)[None], atol=1e-6)
  assert np.abs(straight[-1, 0] - stepped[-1, 0]).max() > 1.0       # the turning bird
  np.testing.assert_allclose(turning[:, 2], straight[:, 2], atol=1e-6)   # no turn: the same
