"""Depth rendering throughput: jaxnav's JAX ray caster vs MuJoCo's C mj_multiRay on the same scenes."""

import os
import time

import jax
import jax.numpy as jnp
import ml_collections
import mujoco
import numpy as np
from absl import flags

from jaxnav import cli
from jaxnav.data import episodes
from jaxnav.render import raycast, reference
from jaxnav.render.camera import Camera
from jaxnav.reporting import device_name, print_table, timed, write_results
from jaxnav.sim import mjcf
from jaxnav.sim.env import Env

_CONFIG = cli.define_config("configs/default.py")
_BATCH = cli.define_numbers("batch", [16, 64, 256], "Worlds rendered per call.")
_RESOLUTION = cli.define_numbers("resolution", [64], "Square image sizes (camera.width = height).")
_SCENES = flags.DEFINE_integer("scenes", 8, "Distinct scenes (the worlds tile them).", lower_bound=1)
_REFERENCE = flags.DEFINE_integer("reference_frames", 64, "Frames rendered by mj_multiRay.",
                                  lower_bound=1)
_THREADS = flags.DEFINE_integer("threads", os.cpu_count(), "mj_multiRay threads.", lower_bound=1)
_OUT = flags.DEFINE_string("out", "runs/benchmarks", "Output folder.")


def _scenes(cfg, num):
  """Environments' render inputs for `num` scenes, seen from their drones' start poses."""
  env = Env(cfg)
  camera = Camera(env)
  models, states, _ = jax.jit(lambda e: episodes.init_batch(env, cfg.seed, e))(jnp.arange(num))
  gather = jax.vmap(lambda m, s: camera.groups.gather(s.data.geom_xpos, s.data.geom_xmat, m.geom_size),
                    in_axes=(env.model_in_axes(), 0))
  prims = gather(models, states)
  cam_pos = states.data.cam_xpos[:, env.camera_id]
  cam_mat = states.data.cam_xmat[:, env.camera_id].reshape(num, 3, 3)
  return env, camera.spec, prims, cam_pos, cam_mat, states


def _reference(cfg, env, spec, states, cam_pos, cam_mat, frames, threads):
  """MjModel/MjData per scene (true sizes compiled in) and mj_multiRay timing over `frames`."""
  num = cam_pos.shape[0]
  sample = episodes.scene_sampler(env, cfg.seed)
  models, datas = [], []
  for e in range(num):
    scene = jax.tree.map(np.asarray, sample(jnp.int32(e)))
    # Default contact flags: without them MuJoCo builds no BVH and mj_multiRay runs ~4x slower,
    # which would flatter the comparison. Rays do not depend on these flags.
    xml = mjcf.build_mjcf(env.layout, cfg, scene).replace('<geom contype="0" conaffinity="0"/>', "<geom/>")
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(states.data.qpos[e])
    d.mocap_pos[:] = np.asarray(states.data.mocap_pos[e])
    mujoco.mj_forward(m, d)
    models.append(m); datas.append(d)
  idx = np.arange(frames) % num
  pos, mat = np.asarray(cam_pos)[idx], np.asarray(cam_mat)[idx]
  t = time.perf_counter()
  depth = [None] * num
  for e in range(num):  # one model per scene: frames of scene e in one threaded call
    sel = idx == e
    depth[e] = reference.multiray_depth_many(models[e], datas[e], pos[sel], mat[sel], spec,
                                             bodyexclude=env.drone_body, threads=threads)
  seconds = time.perf_counter() - t
  return frames / seconds, np.stack([d[0] for d in depth])


def run():
  rows = []
  base = cli.config_value(_CONFIG)
  scenes, threads = _SCENES.value, _THREADS.value
  for res in _RESOLUTION.value:
    cfg = ml_collections.ConfigDict(base.to_dict())
    cfg.camera.width = cfg.camera.height = res
    env, spec, prims, cam_pos, cam_mat, states = _scenes(cfg, scenes)
    ref_fps, ref_depth = _reference(cfg, env, spec, states, cam_pos, cam_mat, _REFERENCE.value,
                                    threads)
    ours = np.asarray(jax.jit(jax.vmap(lambda p, c, m: raycast.render_depth(p, c, m, spec)))(
        prims, cam_pos, cam_mat))
    err = np.abs(ours - ref_depth)
    for batch in _BATCH.value:
      idx = jnp.arange(batch) % scenes
      tile = jax.tree.map(lambda x: x[idx], prims)
      fn = jax.jit(lambda p, c, m: raycast.render_depth_batch(p, c, m, spec))
      compile_s, best = timed(fn, tile, cam_pos[idx], cam_mat[idx])
      fps = batch / best
      rows.append(dict(resolution=f"{res}x{res}", batch=batch, objects=env.layout.num_objects,
                       jax_fps=round(fps), mj_multiray_fps=round(ref_fps), threads=threads,
                       ratio=round(fps / ref_fps, 2), compile_s=round(compile_s, 1),
                       max_err_mm=round(1000 * float(err.max()), 2),
                       px_over_1mm=f"{100 * float(np.mean(err > 1e-3)):.3f}%"))
  print(f"device: {device_name()}")
  print_table(rows)
  print("results:", write_results(_OUT.value, "render", rows))
