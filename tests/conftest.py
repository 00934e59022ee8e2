"""Shared fixtures: a tiny config and one tiny generated dataset for the whole session."""

import os
import pathlib
import tempfile

import jax
import jax.numpy as jnp
import pytest

from jaxnav import config as jconfig
from jaxnav.data.config import physical_memory_bytes
from jaxnav.scene.geometry import Primitives
from jaxnav import transforms as tf


# Identical programs compiled by several tests (and CI reruns) come from this cache; the
# commands the tests start use it too (JAXNAV_JIT_CACHE, `jaxnav.cli.compile_cache`), never
# the user's own.
CACHE = os.environ.get("JAXNAV_TEST_CACHE", os.path.join(tempfile.gettempdir(), "jaxnav-jit-cache"))
jax.config.update("jax_compilation_cache_dir", CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
os.environ["JAXNAV_JIT_CACHE"] = CACHE


WORKER_BYTES = 5 << 30    # a test process peaks at 3.7-4.3 GB (measured)


def pytest_xdist_auto_num_workers(config):
  """`-n auto`: a worker per core, as many as the memory holds."""
  cores, memory = len(os.sched_getaffinity(0)), physical_memory_bytes()
  return max(1, min(cores, memory // WORKER_BYTES)) if memory else cores


def tiny_config():
  """A scene of 27 objects, 32x32 depth, 6 episodes of 24 steps: compiles fast on 2 cores."""
  c = jconfig.defaults()
  c.scene.area_m = 24.0
  c.scene.num_trees = 4
  c.scene.num_fallen_trees = 2
  c.scene.num_rocks = 4
  c.scene.num_rubble = 3
  c.scene.num_bushes = 4
  c.scene.num_foliage = 4
  c.scene.num_birds = 2
  c.scene.victim_distance_m = (6.0, 9.0)
  c.scene.victims_per_episode = 2
  c.camera.width = 32
  c.camera.height = 32
  c.camera.max_range_m = 8.0
  c.camera.candidates = (4, 8, 8, 8)
  c.camera.ring_candidates = (4, 8, 8, 8)   # where a test gives it a ring
  c.expert.nearest = (4, 6, 6, 6)
  c.expert.directions = 8
  c.data.num_episodes = 6
  c.data.steps_per_episode = 24
  c.data.worlds_per_batch = 3
  c.data.split_fractions = (0.5, 0.34, 0.16)
  c.data.min_episode_frames = 4
  c.model.convlstm_features = 8
  c.model.head_hidden = 16
  c.model.victim_embed_dim = 8
  c.model.width = 0.5
  c.model.prev_action_embed_dim = 8      # off by default; on here so its path stays tested
  c.train.seq_len = 4
  c.train.batch_size = 8
  c.train.epochs = 2
  return c


@pytest.fixture(scope="session")
def tiny_cfg():
  return tiny_config()


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> pathlib.Path:
  """A generated tiny dataset directory (generated once per test session)."""
  from jaxnav.data.generate import generate
  out = tmp_path_factory.mktemp("tiny") / "dataset"
  generate(tiny_config(), out, export_scenes=1, progress=False)
  return out


def init_world(env, episode: int = 0):
  """`episodes.init_world` of the env's config, jitted (eager MJX dispatches op by op: ~4x
  slower on 2 cores)."""
  from jaxnav.data import episodes
  return jax.jit(lambda e: episodes.init_world(env, env.cfg.seed, e))(jnp.int32(episode))


def spheres(pos, radius):
  """Hand-built static obstacles: spheres of one radius at pos (N, 3), nothing else."""
  e3 = jnp.zeros((0, 3))
  pos = jnp.asarray(pos, jnp.float32).reshape(-1, 3)
  return Primitives(pos, jnp.full((pos.shape[0],), radius, jnp.float32), e3, jnp.zeros((0, 3, 3)),
                    e3, e3, jnp.zeros((0, 3, 3)), jnp.zeros(0), jnp.zeros(0), e3,
                    jnp.zeros((0, 3, 3)), e3, jnp.float32(0.0))


def hovering(env, model, data, pos):
  """The MJX data with the drone at rest at pos (3,), facing +x, poses updated."""
  q = tf.quat_from_axis_angle(jnp.array([0.0, 0.0, 1.0]), 0.0)
  return env._pose(model, data.replace(qpos=data.qpos.at[:3].set(jnp.asarray(pos, jnp.float32))
                                       .at[3:7].set(q), qvel=jnp.zeros_like(data.qvel)))
