"""Episodes: which world episode id `i` is, and which ids each split (and the unseen scenes) holds.

Every episode is a pure function of (config, seed, episode id): its scene, its birds' noise
and its action noise come from `episode_keys(seed, id)`, whatever else is generated. The ids
fall in three ranges that never meet, whatever the dataset's size:

  0 .. data.num_episodes - 1      the dataset's, split in order (train first, then val, test)
  TUNE_BASE + i                   "tune": scenes in no dataset for choosing a recipe or a
                                  DAgger round by flying (never reported)
  UNSEEN_BASE + i                 "unseen": scenes in no dataset that reports fly and nothing
                                  else ever sees, the same for every run of a seed
  FRESH_BASE + r * 2**20 + i      the fresh scenes DAgger round r flies (`dagger.scenes`)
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


UNSEEN_EPISODES = 200   # scenes flown for "tune" and "unseen" unless told otherwise
TUNE_BASE = 1 << 28     # data.num_episodes stays below this (its check)
UNSEEN_BASE = 1 << 29
FRESH_BASE = 1 << 30
FRESH_PER_ROUND = 1 << 20
SPLITS = ("train", "val", "test", "tune", "unseen")
HELD_OUT = {"tune": TUNE_BASE, "unseen": UNSEEN_BASE}


def episode_ids(cfg, split: str, episodes: int | None = None) -> np.ndarray:
  """The episode ids a split flies, the first `episodes` of them. "tune" and "unseen": scenes
  in no dataset, as many as asked for (UNSEEN_EPISODES by default); "tune" to choose by,
  "unseen" to report (none of them ever trained, validated or tuned on)."""
  if split not in SPLITS:
    raise DataError(f"unknown split '{split}'; one of {', '.join(SPLITS)}")
  if split in HELD_OUT:
    count = UNSEEN_EPISODES if episodes is None else episodes
    if not 0 < count <= TUNE_BASE:
      raise DataError(f"{count} {split} episodes asked for; between 1 and {TUNE_BASE}")
    return np.arange(HELD_OUT[split], HELD_OUT[split] + count)
  ids = np.asarray(split_of_episodes(cfg.data.num_episodes, cfg.data.split_fractions)[split])
  if not ids.size:
    raise DataError(f"the run's config gives the '{split}' split no episodes "
                    f"(data.split_fractions={tuple(cfg.data.split_fractions)})")
  if episodes is not None and episodes > ids.size:
    raise DataError(f"{episodes} episodes asked for, but the '{split}' split holds {ids.size}; "
                    "ask for fewer, or fly --split=unseen (new scenes)")
  return ids[:episodes]


def fresh_ids(round_: int, count: int) -> np.ndarray:
  """The ids of `count` fresh scenes for DAgger round `round_` (1-based): new in every round,
  never a dataset's or an unseen report's scene."""
  if not 0 < count <= FRESH_PER_ROUND or not 0 < round_ < FRESH_BASE // FRESH_PER_ROUND - 1:
    raise DataError(f"fresh scenes: round {round_}, {count} scenes is out of range")
  return FRESH_BASE + round_ * FRESH_PER_ROUND + np.arange(count)
