"""Episodes: which world episode id `i` is, and which ids each split (and the unseen scenes) holds.

Every episode is a pure function of (config, seed, episode id): its scene, its birds' noise
and its action noise come from `episode_keys(seed, id)`, whatever else is generated. Ids
`0 .. data.num_episodes - 1` are the dataset's, split in order (train first); ids from
`data.num_episodes` on are scenes no run trains or validates on ("unseen").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import expert
from jaxnav.errors import DataError
from jaxnav.sim.env import Env


def episode_keys(seed: int, episode: jnp.ndarray):
  """(scene, bird noise, action noise) keys of one episode."""
  key = jax.random.fold_in(jax.random.PRNGKey(seed), episode)
  return jax.random.split(key, 3)


def scene_sampler(env: Env, seed: int):
  """jit(episode id) -> that episode's SceneParams, the same scene `init_world` builds."""
  return jax.jit(lambda episode: env.sample_scene(episode_keys(seed, episode)[0]))


def init_world(env: Env, seed: int, episode: jnp.ndarray):
  """Scene, MJX model and initial state of one episode."""
  k_scene, k_birds, k_noise = episode_keys(seed, episode)
  scene = env.sample_scene(k_scene)
  model = env.world_model(scene)
  return scene, model, expert.prepare(env, env.reset(model, scene, k_birds)), k_noise


def init_batch(env: Env, seed: int, episodes: jnp.ndarray):
  """Batched (models, states, noise keys) for episode ids (W,)."""
  keys = jax.vmap(lambda e: episode_keys(seed, e))(episodes)            # (W, 3, key)
  scenes = jax.vmap(env.sample_scene)(keys[:, 0])
  models, in_axes = env.batched_model(scenes)
  states = jax.vmap(env.reset, in_axes=(in_axes, 0, 0))(models, scenes, keys[:, 1])
  states = expert.prepare_batch(env, states)
  return models, states, keys[:, 2]


def split_of_episodes(num_episodes: int, fractions) -> dict[str, range]:
  """Contiguous episode-id ranges per split. Scenes are iid, so this is a random split by scene."""
  n_train = int(round(fractions[0] * num_episodes))
  n_val = int(round(fractions[1] * num_episodes))
  n_val = min(n_val, num_episodes - n_train)
  return {"train": range(0, n_train), "val": range(n_train, n_train + n_val),
          "test": range(n_train + n_val, num_episodes)}


UNSEEN_EPISODES = 200   # scenes flown for split "unseen" unless told otherwise


def episode_ids(cfg, split: str, episodes: int | None = None) -> np.ndarray:
  """The episode ids a split flies, the first `episodes` of them. "unseen": scenes after the
  dataset's last (ids num_episodes, num_episodes + 1, ...), in no split: as many held-out
  scenes as asked for (UNSEEN_EPISODES by default), none of them ever trained or validated on."""
  if split == "unseen":
    return np.arange(cfg.data.num_episodes, cfg.data.num_episodes + (episodes or UNSEEN_EPISODES))
  ids = np.asarray(split_of_episodes(cfg.data.num_episodes, cfg.data.split_fractions)[split])
  if not ids.size:
    raise DataError(f"the run's config gives the '{split}' split no episodes "
                    f"(data.split_fractions={tuple(cfg.data.split_fractions)})")
  return ids[:episodes]
