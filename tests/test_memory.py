"""The pilots' memory of what the camera saw (`render.memory`) against NumPy loops."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import transforms as tf
from jaxnav.render import memory, raycast

CAMERA = raycast.CameraSpec(width=16, height=12, fovy_deg=60.0, max_range_m=12.0, candidates=(1, 1, 1, 1))
SPEC = memory.MemorySpec(frames=3, block=4, directions=8, radius_m=0.5, range_m=5.0)


def random_pose(rng):
  q = rng.normal(size=4)
  mat = np.asarray(tf.quat_to_mat(jnp.asarray(q / np.linalg.norm(q), jnp.float32)))
  return rng.normal(size=3).astype(np.float32), mat.astype(np.float32)


def random_depth(rng):
  depth = rng.uniform(0.5, 8.0, size=(CAMERA.height, CAMERA.width)).astype(np.float32)
  depth[rng.uniform(size=depth.shape) < 0.3] = 0.0                   # no return
  depth[:4, :4] = 0.0                                                # a block with none
  return depth


def numpy_points(depth, cam_pos, cam_mat, block):
  rays = raycast.ray_directions(CAMERA).reshape(CAMERA.height, CAMERA.width, 3).astype(np.float64)
  pts, valid = [], []
  for bi in range(CAMERA.height // block):
    for bj in range(CAMERA.width // block):
      best = None
      for i in range(bi * block, (bi + 1) * block):
        for j in range(bj * block, (bj + 1) * block):
          if depth[i, j] > 0 and (best is None or depth[i, j] < depth[best]):
            best = (i, j)
      if best is None:
        pts.append(np.zeros(3)), valid.append(False)
        continue
      ray = rays[best]
      pts.append(cam_pos + cam_mat @ (ray * depth[best] / -ray[2]))
      valid.append(True)
  return np.array(pts), np.array(valid)


def numpy_clearance(points, valid, pos, yaw, directions, radius, range_m):
  out = np.full(directions, range_m)
  for k in range(directions):
    b = 2 * np.pi * k / directions
    for p, ok in zip(points.reshape(-1, 3), valid.reshape(-1)):
      rel = p - pos
      x = np.cos(yaw) * rel[0] + np.sin(yaw) * rel[1]
      y = -np.sin(yaw) * rel[0] + np.cos(yaw) * rel[1]
      along, across = np.cos(b) * x + np.sin(b) * y, -np.sin(b) * x + np.cos(b) * y
      if ok and 0 < along < range_m and across ** 2 + rel[2] ** 2 < radius ** 2:
        out[k] = min(out[k], along)
  return out


def test_a_frame_adds_the_nearest_return_of_each_block_as_a_world_point():
  rng = np.random.default_rng(0)
  depth = random_depth(rng)
  cam_pos, cam_mat = random_pose(rng)
  pts, valid = memory.frame_points(CAMERA, jnp.asarray(depth), cam_pos, cam_mat, 4)
  ref, ref_valid = numpy_points(depth, cam_pos, cam_mat, 4)
  np.testing.assert_array_equal(np.asarray(valid), ref_valid)
  assert not ref_valid[0] and ref_valid.sum() > 5
  np.testing.assert_allclose(np.asarray(pts)[ref_valid], ref[ref_valid], atol=2e-5)


def test_clearance_is_the_nearest_remembered_point_in_each_headings_tube():
  rng = np.random.default_rng(1)
  pos = np.array([0.3, -0.2, 1.0], np.float32)
  yaw = 0.7
  quat = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)], np.float32)
  points = (pos + rng.uniform(-4, 4, size=(3, 40, 3)) * np.array([1, 1, 0.15])).astype(np.float32)
  valid = rng.uniform(size=(3, 40)) < 0.8
  mem = memory.PointMemory(points=jnp.asarray(points), valid=jnp.asarray(valid), count=jnp.int32(3))
  got = np.asarray(memory.clearance(mem, pos, quat, 8, 0.5, 5.0))
  ref = numpy_clearance(points, valid, pos, yaw, 8, 0.5, 5.0)
  assert np.sum(ref < 5.0) >= 4                                       # most headings see a point
  np.testing.assert_allclose(got, ref, atol=1e-5)


def test_a_point_at_bearing_b_shows_at_minus_b_in_the_mirror_headings():
  perm = memory.mirror_directions(8)
  np.testing.assert_array_equal(perm, [0, 7, 6, 5, 4, 3, 2, 1])
  pos, quat = np.zeros(3, np.float32), np.array([1, 0, 0, 0], np.float32)
  one = lambda y: memory.clearance(memory.PointMemory(
      points=jnp.array([[[1.0, y, 0.0]]]), valid=jnp.ones((1, 1), bool), count=jnp.int32(1)),
      pos, quat, 8, 0.5, 5.0)
  np.testing.assert_allclose(np.asarray(one(-1.0)), np.asarray(one(1.0))[perm])


def test_the_ring_forgets_the_oldest_frame():
  mem = memory.empty(2, 1)
  for k in range(3):
    mem = memory.remember(mem, jnp.full((1, 3), float(k)), jnp.ones(1, bool))
  assert sorted(np.asarray(mem.points)[:, 0, 0].tolist()) == [1.0, 2.0]


def test_stored_frames_replay_as_a_flight_remembers_them():
  rng = np.random.default_rng(2)
  episode = np.array([4, 4, 4, 4, 7, 7, 7, 4, 4])                     # a gap restarts the memory
  step = np.array([0, 1, 2, 3, 0, 1, 2, 5, 6])
  n = len(episode)
  poses = [random_pose(rng) for _ in range(n)]
  yaw = rng.uniform(-3, 3, size=n)
  frames = dict(episode=episode, step=step,
                depth_mm=np.stack([np.asarray(raycast.depth_to_mm(random_depth(rng))) for _ in range(n)]),
                cam_pos=np.stack([p for p, _ in poses]), cam_mat=np.stack([m.reshape(9) for _, m in poses]),
                pos=rng.normal(size=(n, 3)).astype(np.float32) * 0.5,
                quat=np.stack([[np.cos(a / 2), 0, 0, np.sin(a / 2)] for a in yaw]).astype(np.float32))
  got = memory.clearance_of_frames(SPEC, CAMERA, frames, episodes_per_call=2)
  observe = jax.jit(lambda m, *a: memory.observe(SPEC, CAMERA, m, *a))
  for i in range(n):
    if i == 0 or episode[i] != episode[i - 1] or step[i] != step[i - 1] + 1:
      mem = memory.start(SPEC, CAMERA)
    mem, clear = observe(mem, raycast.mm_to_depth(frames["depth_mm"][i]), frames["cam_pos"][i],
                         frames["cam_mat"][i].reshape(3, 3), frames["pos"][i], frames["quat"][i])
    np.testing.assert_allclose(got[i], np.asarray(clear), atol=1e-5, err_msg=f"frame {i}")
  assert np.any(got < SPEC.range_m)
