"""Tests for jaxnav.render: closed-form depths, adapter checks, agreement with mj_multiRay."""

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxnav.render import raycast, reference
from jaxnav.scene.geometry import GeomGroups, Primitives

SPEC = raycast.CameraSpec(width=64, height=64, fovy_deg=60.0, max_range_m=12.0)
ODD = raycast.CameraSpec(width=33, height=33, fovy_deg=60.0, max_range_m=12.0,
                         candidates=(4, 4, 4, 4))  # odd: the centre pixel is the optical axis
NO_GROUND = -1e9


# ----------------------------------------------------------------- helpers


def _prims(spheres=(), ellipsoids=(), capsules=(), boxes=(), ground_z=NO_GROUND):
  """Primitives from lists of (pos, radius) / (pos, mat, radii) / (pos, mat, r, h) / (pos, mat, half)."""
  def arr(items, i, shape):
    return jnp.asarray(np.array([x[i] for x in items], np.float32).reshape((len(items),) + shape))
  return Primitives(
      sphere_pos=arr(spheres, 0, (3,)), sphere_radius=arr(spheres, 1, ()),
      ellipsoid_pos=arr(ellipsoids, 0, (3,)), ellipsoid_mat=arr(ellipsoids, 1, (3, 3)),
      ellipsoid_radii=arr(ellipsoids, 2, (3,)),
      capsule_pos=arr(capsules, 0, (3,)), capsule_mat=arr(capsules, 1, (3, 3)),
      capsule_radius=arr(capsules, 2, ()), capsule_half_length=arr(capsules, 3, ()),
      box_pos=arr(boxes, 0, (3,)), box_mat=arr(boxes, 1, (3, 3)), box_half=arr(boxes, 2, (3,)),
      ground_z=jnp.float32(ground_z))


def _look(yaw, pitch=0.0, roll=0.0):
  """Camera-to-world rotation: level camera facing world direction `yaw`, then pitch, roll."""
  fwd = np.array([np.cos(yaw), np.sin(yaw), 0.0])
  right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
  level = np.stack([right, [0.0, 0.0, 1.0], -fwd], axis=1)
  cp, sp, cr, sr = np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
  rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
  rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
  return level @ rx @ rz


FORWARD_X = _look(0.0)  # looks along world +x, image up = world +z


def _rand_quat(rng):
  q = rng.normal(size=4)
  return q / np.linalg.norm(q)


def _axis_quat(axis, angle):
  axis = np.asarray(axis, float) / np.linalg.norm(axis)
  return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def forest_xml(rng, half_extent=25.0, n_trunk=100, n_canopy=90, n_foliage=90, n_bush=80,
               n_rock=140, n_bird=20):
  """Forest-like MJCF: ~540 world geoms over a 50x50 m area, mocap birds, infinite ground."""
  fmt = lambda a: ' '.join(f'{x:.7g}' for x in np.atleast_1d(a))
  xy = lambda: rng.uniform(-half_extent, half_extent, 2)
  geoms = ['<geom name="ground" type="plane" size="0 0 0.1"/>']
  for _ in range(n_trunk):       # radius 0.1-0.4, half-length 1-4: upright, tilted, fallen
    r, h = rng.uniform(0.1, 0.4), rng.uniform(1.0, 4.0)
    kind = rng.uniform()
    if kind < 0.7:
      quat, z = np.array([1.0, 0, 0, 0]), h + r
    elif kind < 0.9:
      tilt = rng.uniform(0.1, 0.5)
      quat, z = _axis_quat([*rng.normal(size=2), 0], tilt), h * np.cos(tilt) + r
    else:
      quat, z = _axis_quat([*rng.normal(size=2), 0], np.pi / 2), r
    geoms.append(f'<geom type="capsule" pos="{fmt(xy())} {z:.7g}" size="{r:.7g} {h:.7g}" '
                 f'quat="{fmt(quat)}"/>')
  for n, rad, zlo, zhi in [(n_canopy, (1.0, 3.0), 4.0, 9.0), (n_foliage, (0.3, 1.2), 0.3, 6.0)]:
    for _ in range(n):
      geoms.append(f'<geom type="ellipsoid" pos="{fmt(xy())} {rng.uniform(zlo, zhi):.7g}" '
                   f'size="{fmt(rng.uniform(*rad, 3))}" quat="{fmt(_rand_quat(rng))}"/>')
  for _ in range(n_bush):        # bushes 0.3-1 m
    r = rng.uniform(0.3, 1.0)
    geoms.append(f'<geom type="sphere" pos="{fmt(xy())} {rng.uniform(0, r):.7g}" size="{r:.7g}"/>')
  for _ in range(n_rock):        # rocks / rubble 0.2-1.5 m half extents
    geoms.append(f'<geom type="box" pos="{fmt(xy())} {rng.uniform(0, 1):.7g}" '
                 f'size="{fmt(rng.uniform(0.2, 1.5, 3))}" quat="{fmt(_rand_quat(rng))}"/>')
  birds = []
  for i in range(n_bird):        # birds 0.15-0.3 m; mocap so they can be moved per frame
    r = rng.uniform(0.15, 0.3)
    shape = (f'type="sphere" size="{r:.7g}"' if i % 2 else
             f'type="ellipsoid" size="{r:.7g} {0.5 * r:.7g} {0.4 * r:.7g}"')
    birds.append(f'<body name="bird{i}" mocap="true" pos="0 0 3"><geom {shape}/></body>')
  return ('<mujoco><worldbody>\n' + '\n'.join(geoms) + '\n' + '\n'.join(birds)
          + '\n</worldbody></mujoco>')


def random_cameras(rng, n, half_extent=20.0):
  """Camera at z 1-4 m, random yaw, pitch and roll within +-20 degrees."""
  pos = np.concatenate([rng.uniform(-half_extent, half_extent, (n, 2)),
                        rng.uniform(1.0, 4.0, (n, 1))], axis=1)
  lim = np.deg2rad(20.0)
  mats = np.stack([_look(rng.uniform(-np.pi, np.pi), rng.uniform(-lim, lim),
                         rng.uniform(-lim, lim)) for _ in range(n)])
  return pos, mats


def _assert_matches(depth, ref, tol_m=1e-3, max_bad_frac=1e-3):
  err = np.abs(np.asarray(depth, np.float64) - ref)
  bad = np.mean(err > tol_m)
  assert bad <= max_bad_frac, f'{bad:.4%} of pixels off by > {tol_m} m (max {err.max():.4f} m)'


@functools.lru_cache(maxsize=None)
def _forest(seed):
  rng = np.random.default_rng(seed)
  m = mujoco.MjModel.from_xml_string(forest_xml(rng))
  d = mujoco.MjData(m)
  d.mocap_pos[:] = np.concatenate([rng.uniform(-20, 20, (m.nmocap, 2)),
                                   rng.uniform(1, 6, (m.nmocap, 1))], axis=1)
  d.mocap_quat[:] = np.stack([_rand_quat(rng) for _ in range(m.nmocap)])
  mujoco.mj_forward(m, d)
  return m, d


# ----------------------------------------------------------------- camera spec


@pytest.mark.parametrize('field,value', [
    ('width', 0), ('height', -4), ('width', 2.5), ('fovy_deg', 0.0), ('fovy_deg', 180.0),
    ('max_range_m', 0.0), ('max_range_m', float('inf')), ('candidates', (1, 2, -1, 3)),
    ('candidates', (1, 2, 3))])
def test_camera_spec_rejects_bad_fields(field, value):
  with pytest.raises(ValueError, match=field):
    raycast.CameraSpec(**{field: value})


def test_camera_spec_is_hashable_static_arg():
  a = raycast.CameraSpec(candidates=[1, 2, 3, 4])
  assert a.candidates == (1, 2, 3, 4)
  assert hash(a) == hash(raycast.CameraSpec(candidates=(1, 2, 3, 4)))


def test_intrinsics_and_ray_directions():
  spec = raycast.CameraSpec(width=8, height=6, fovy_deg=90.0)
  fx, fy, cx, cy = raycast.intrinsics(spec)
  assert (fx, fy, cx, cy) == pytest.approx((3.0, 3.0, 4.0, 3.0))
  rays = raycast.ray_directions(spec).reshape(6, 8, 3)
  np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, rtol=1e-12)
  assert np.all(rays[..., 2] < 0)                          # looks along -z
  assert np.all(rays[0, :, 1] > 0) and np.all(rays[-1, :, 1] < 0)   # row 0 is the top
  assert np.all(rays[:, 0, 0] < 0) and np.all(rays[:, -1, 0] > 0)   # +x is image right
  # Pixel centres: the top-left ray passes through (-(cx - 0.5)/fx, (cy - 0.5)/fy, -1).
  np.testing.assert_allclose(rays[0, 0] / -rays[0, 0, 2], [-3.5 / 3, 2.5 / 3, -1.0])


def test_depth_mm_round_trip():
  depth = jnp.array([0.0, 0.0004, 0.0006, 1.2346, 70.0], jnp.float32)
  mm = raycast.depth_to_mm(depth)
  assert mm.dtype == jnp.uint16
  np.testing.assert_array_equal(np.asarray(mm), [0, 0, 1, 1235, 65535])
  np.testing.assert_allclose(np.asarray(raycast.mm_to_depth(mm))[:4], [0, 0, 0.001, 1.235],
                             atol=1e-7)


# ----------------------------------------------------------------- closed-form scenes


def test_ground_from_above_is_height_everywhere():
  h = 2.5
  depth = raycast.render_depth(_prims(ground_z=0.0), jnp.array([3.0, -7.0, h]), np.eye(3), SPEC)
  np.testing.assert_allclose(np.asarray(depth), h, rtol=1e-6)


def test_nothing_in_range_is_zero():
  prims = _prims(spheres=[([20.0, 0, 0], 1.0), ([-5.0, 0, 0], 1.0)], ground_z=NO_GROUND)
  depth = raycast.render_depth(prims, jnp.zeros(3), FORWARD_X, SPEC)
  assert np.all(np.asarray(depth) == 0.0)
  # Ground below but only seen beyond 12 m when looking up.
  depth = raycast.render_depth(_prims(ground_z=0.0), jnp.array([0, 0, 1.0]),
                               _look(0.0, pitch=np.deg2rad(40)), SPEC)
  assert np.all(np.asarray(depth) == 0.0)


def test_sphere_ahead_centre_depth():
  dist, r = 6.0, 0.75
  prims = _prims(spheres=[([dist, 0, 0], r)])
  depth = np.asarray(raycast.render_depth(prims, jnp.zeros(3), FORWARD_X, ODD))
  assert depth[16, 16] == pytest.approx(dist - r, abs=1e-5)
  assert depth[0, 0] == 0.0 and depth.max() < dist


def test_ellipsoid_box_capsule_ahead_centre_depth():
  dist = 7.0
  side_on = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], np.float64)   # local z -> world y
  end_on = np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], np.float64)    # local z -> world x
  cases = [
      (_prims(ellipsoids=[([dist, 0, 0], np.eye(3), [0.5, 1.0, 2.0])]), dist - 0.5),
      (_prims(boxes=[([dist, 0, 0], np.eye(3), [0.4, 1.0, 1.0])]), dist - 0.4),
      (_prims(capsules=[([dist, 0, 0], side_on, 0.3, 1.5)]), dist - 0.3),
      (_prims(capsules=[([dist, 0, 0], end_on, 0.3, 1.5)]), dist - 1.5 - 0.3),
  ]
  for prims, expected in cases:
    depth = np.asarray(raycast.render_depth(prims, jnp.zeros(3), FORWARD_X, ODD))
    assert depth[16, 16] == pytest.approx(expected, abs=1e-5)


def test_box_face_is_flat_in_z_depth():
  # A face parallel to the image plane has constant z-depth over its projection.
  dist, half = 5.0, np.array([0.5, 1.0, 0.8])
  prims = _prims(boxes=[([dist, 0, 0], np.eye(3), half)])
  depth = np.asarray(raycast.render_depth(prims, jnp.zeros(3), FORWARD_X, ODD))
  fx, _, cx, cy = raycast.intrinsics(ODD)
  cols = np.abs(np.arange(33) + 0.5 - cx) / fx * (dist - half[0])   # lateral offset, metres
  inside = (cols[None, :] < half[1] - 0.01) & (cols[:, None] < half[2] - 0.01)
  assert inside.sum() > 20
  np.testing.assert_allclose(depth[inside], dist - half[0], atol=1e-5)


def test_camera_inside_sphere_sees_exit_as_mujoco():
  prims = _prims(spheres=[([0.5, 0, 0], 2.0)])
  depth = np.asarray(raycast.render_depth(prims, jnp.zeros(3), FORWARD_X, ODD))
  assert depth[16, 16] == pytest.approx(2.5, abs=1e-5)


# ----------------------------------------------------------------- culling budget


def test_overflow_counts_dropped_in_view_geoms_and_keeps_nearest():
  spec = raycast.CameraSpec(width=16, height=16, candidates=(2, 0, 0, 0))
  # Four spheres straight ahead (all in view), one behind.
  spheres = [([x, 0, 0], 0.2) for x in (3.0, 5.0, 7.0, 9.0, -3.0)]
  depth, over = raycast.render_depth(_prims(spheres=spheres), jnp.zeros(3), FORWARD_X, spec,
                                     return_overflow=True)
  np.testing.assert_array_equal(np.asarray(over), [2, 0, 0, 0])
  assert np.asarray(depth)[7:9, 7:9].max() < 3.0          # nearest kept
  # A zero budget for a type counts every in-view geom of it.
  _, over = raycast.render_depth(
      _prims(boxes=[([4.0, 0, 0], np.eye(3), [0.3, 0.3, 0.3])]), jnp.zeros(3), FORWARD_X, spec,
      return_overflow=True)
  np.testing.assert_array_equal(np.asarray(over), [0, 0, 0, 1])


# ----------------------------------------------------------------- adapter


def _xml(body):
  return f'<mujoco><worldbody>{body}</worldbody></mujoco>'


@pytest.mark.parametrize('geom,type_name', [
    ('<geom name="trunk" type="cylinder" size="0.2 1"/>', 'CYLINDER'),
    ('<geom name="trunk" type="mesh" mesh="tet"/>', 'MESH')])
def test_adapter_rejects_unsupported_geoms(geom, type_name):
  m = mujoco.MjModel.from_xml_string(
      '<mujoco><asset><mesh name="tet" vertex="0 0 0 1 0 0 0 1 0 0 0 1"/></asset>'
      f'<worldbody><geom type="sphere" size="1"/>{geom}</worldbody></mujoco>')
  with pytest.raises(ValueError, match=f'trunk.*{type_name}'):
    GeomGroups.from_model(m)


def test_adapter_rejects_tilted_or_extra_planes():
  m = mujoco.MjModel.from_xml_string(_xml('<geom type="plane" size="0 0 1" euler="0.3 0 0"/>'))
  with pytest.raises(ValueError, match='horizontal'):
    GeomGroups.from_model(m)
  m = mujoco.MjModel.from_xml_string(_xml('<geom type="plane" size="0 0 1"/>'
                                          '<geom type="plane" size="0 0 1" pos="0 0 1"/>'))
  with pytest.raises(ValueError, match='one plane'):
    GeomGroups.from_model(m)


def test_adapter_groups_and_gather_without_plane():
  m = mujoco.MjModel.from_xml_string(_xml(
      '<geom type="plane" size="0 0 1"/><geom type="sphere" size="0.5" pos="3 0 0"/>'
      '<geom type="box" size="1 1 1" pos="9 0 0" rgba="1 1 1 0"/>'
      '<geom type="capsule" size="0.2 1" pos="0 3 1"/>'))
  groups = GeomGroups.from_model(m)               # the transparent box is skipped
  assert (groups.sphere.tolist(), groups.capsule.tolist(), groups.box.size) == ([1], [3], 0)
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  no_ground = GeomGroups.from_model(m, [1, 3])
  prims = no_ground.gather(d.geom_xpos, d.geom_xmat, m.geom_size)
  assert prims.capsule_half_length.tolist() == [1.0] and float(prims.ground_z) < -1e6
  depth = raycast.render_depth(prims, jnp.array([0, 0, 1.0]), np.eye(3), SPEC)
  assert np.all(np.asarray(depth) == 0.0)                 # looking down at no ground


def test_adapter_with_mjx_data_matches_reference():
  from mujoco import mjx
  m = mujoco.MjModel.from_xml_string(
      '<mujoco><default><geom contype="0" conaffinity="0"/></default><worldbody>'
      '<geom name="ground" type="plane" size="0 0 0.1"/>'
      '<geom type="ellipsoid" size="1 0.5 0.7" pos="5 1 2" euler="0.3 0.2 0.1"/>'
      '<body pos="4 -1 1.5"><freejoint/><geom type="box" size="0.3 0.4 0.5"/>'
      '<geom type="capsule" size="0.1 0.5" pos="0 1 0" euler="1 0 0"/></body>'
      '<body mocap="true" pos="3 0 2.5"><geom type="sphere" size="0.25"/></body>'
      '</worldbody></mujoco>')
  qpos = np.array([4.0, -1.0, 1.5, *_axis_quat([1, 2, 3], 0.7)])
  mx = mjx.put_model(m)
  dx = jax.jit(mjx.kinematics)(mx, mjx.make_data(mx).replace(qpos=jnp.asarray(qpos)))
  groups = GeomGroups.from_model(m)
  cam_pos, cam_mat = np.array([0.0, 0.0, 2.0]), _look(0.1, -0.2)
  depth = raycast.render_depth(groups.gather(dx.geom_xpos, dx.geom_xmat, mx.geom_size),
                               cam_pos, cam_mat, SPEC)
  d = mujoco.MjData(m)
  d.qpos[:] = qpos
  mujoco.mj_forward(m, d)
  ref = reference.multiray_depth(m, d, cam_pos, cam_mat, SPEC)
  assert np.mean(ref > 0) > 0.5
  _assert_matches(depth, ref)


# ----------------------------------------------------------------- forest vs mj_multiRay


def test_forest_matches_mj_multiray():
  m, d = _forest(0)
  groups = GeomGroups.from_model(m)
  assert groups.num_geoms == m.ngeom
  prims = groups.gather(d.geom_xpos, d.geom_xmat, m.geom_size)
  cam_pos, cam_mat = random_cameras(np.random.default_rng(1), 12)
  cam_pos[0], cam_mat[0] = d.geom_xpos[groups.capsule[0]], _look(0.4)
  # ^ one camera inside a trunk: MuJoCo reports the exit point; so must we.
  depth, over = jax.jit(jax.vmap(
      lambda p, r: raycast.render_depth(prims, p, r, SPEC, return_overflow=True)))(
          cam_pos, cam_mat)
  ref = reference.multiray_depth_many(m, d, cam_pos, cam_mat, SPEC)
  assert np.all(np.asarray(over) == 0)
  assert 0.3 < np.mean(ref > 0) < 0.99                     # scenes are neither empty nor walls
  _assert_matches(depth, ref)
  # Every primitive type is actually seen (via the reference's geom ids).
  seen = set()
  for pos, mat in zip(cam_pos, cam_mat):
    vec = (raycast.ray_directions(SPEC) @ mat.T).ravel()
    geomid, dist = np.zeros(SPEC.width * SPEC.height, np.int32), np.zeros(SPEC.width * SPEC.height)
    mujoco.mj_multiRay(m, d, pos, vec, None, 1, -1, geomid, dist, None, geomid.size, 20.0)
    seen |= set(m.geom_type[geomid[geomid >= 0]].tolist())
  assert {0, 2, 3, 4, 6} <= seen


def test_batch_chunked_matches_single_and_reference():
  m, d = _forest(1)
  groups = GeomGroups.from_model(m)
  rng = np.random.default_rng(2)
  cam_pos, cam_mat = random_cameras(rng, 5)
  # Different worlds: each frame moves the birds.
  datas, xpos, xmat = [], [], []
  for _ in range(5):
    dd = mujoco.MjData(m)
    dd.mocap_pos[:] = np.concatenate([rng.uniform(-20, 20, (m.nmocap, 2)),
                                      rng.uniform(1, 6, (m.nmocap, 1))], axis=1)
    mujoco.mj_forward(m, dd)
    datas.append(dd)
    xpos.append(dd.geom_xpos.copy())
    xmat.append(dd.geom_xmat.copy())
  size = np.broadcast_to(m.geom_size, (5,) + m.geom_size.shape)
  prims = jax.jit(jax.vmap(groups.gather))(jnp.asarray(np.stack(xpos)), jnp.asarray(np.stack(xmat)),
                                  jnp.asarray(size))
  full = raycast.render_depth_batch(prims, cam_pos, cam_mat, SPEC)
  chunked = raycast.render_depth_batch(prims, cam_pos, cam_mat, SPEC, chunk_size=2)
  assert full.shape == (5, 64, 64) and full.dtype == jnp.float32
  np.testing.assert_allclose(np.asarray(chunked), np.asarray(full), atol=1e-6)
  ref = reference.multiray_depth_many(m, datas, cam_pos, cam_mat, SPEC, threads=2)
  _assert_matches(full, ref)
  # The threaded reference equals the single-frame reference.
  np.testing.assert_array_equal(ref[3], reference.multiray_depth(m, datas[3], cam_pos[3],
                                                                 cam_mat[3], SPEC))
  with pytest.raises(ValueError, match='chunk_size'):
    raycast.render_depth_batch(prims, cam_pos, cam_mat, SPEC, chunk_size=0)


def test_renderer_traces_matmuls_at_full_precision():
  # On GPUs float32 matmuls default to TF32; the data engine must not (jaxnav/numerics.py).
  spec = raycast.CameraSpec(width=8, height=8, fovy_deg=60.0, max_range_m=10.0,
                            candidates=(2, 2, 2, 2))
  e3 = jnp.zeros((1, 3))
  prims = Primitives(e3 + 3.0, jnp.ones(1), e3 + 3.0, jnp.eye(3)[None], jnp.ones((1, 3)), e3,
                     jnp.eye(3)[None], jnp.ones(1), jnp.ones(1), e3, jnp.eye(3)[None],
                     jnp.ones((1, 3)), jnp.float32(0.0))
  text = raycast.render_depth.lower(prims, jnp.zeros(3), jnp.eye(3), spec).as_text()
  dots = [line for line in text.splitlines() if "dot_general" in line]
  assert dots and all("HIGHEST" in line for line in dots)
