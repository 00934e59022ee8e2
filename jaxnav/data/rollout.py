"""Labelled rollouts: many worlds stepped in parallel, the expert labelling every frame.

Every episode is a pure function of (config, seed, episode id): its scene, its birds'
noise and its action noise come from `episode_keys(seed, id)`. `replay` feeds stored
executed actions back through the same simulator.
"""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxnav import expert
from jaxnav.render import raycast
from jaxnav.sim.env import Env, EnvState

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


def record(env: Env, model, state: EnvState) -> tuple[dict, jnp.ndarray]:
  """The stored fields of the current frame (before the action), and the expert's label."""
  obs = env.observe(model, state)
  data = state.data
  frame = dict(
      depth_mm=raycast.depth_to_mm(obs.depth_m), victim=obs.victim,
      pos=data.qpos[:3], quat=data.qpos[3:7], vel=data.qvel[:3], ang_vel=data.qvel[3:6],
      cam_pos=obs.cam_pos, cam_mat=obs.cam_mat.reshape(9), birds=state.birds.pos,
      victim_index=state.victim_index, alive=state.alive, step=state.step)
  return frame, expert.act(env, state)


def fly_step(env: Env, model, state: EnvState, key, chosen, noise_prob, plan=None):
  """One control step of the chosen action, replaced by a random other one with probability
  noise_prob: (next state with the expert's memory of the step, key, the action flown).
  plan: what the expert would have flown (its memory with `expert.memory = "plan"`); the
  chosen action when None."""
  key, sub = jax.random.split(key)
  executed = expert.perturb(sub, chosen, env.actions.shape[0], noise_prob)
  stepped = env.step(model, state, executed)
  return expert.remember(env, stepped, chosen if plan is None else plan), key, executed


def _control_step(env: Env, model, policy, expert_prob, carry, _):
  """One recorded step. Without a policy the expert flies its label with the config's
  executed-action noise (the dataset); with one, the policy flies (the expert's label with
  probability expert_prob instead) and the expert only labels (DAgger)."""
  state, memory, key = carry
  frame, label = record(env, model, state)
  if policy is None:
    chosen, noise = label, env.cfg.expert.action_noise_prob
  else:
    memory, own = policy.act(memory, env, model, state)
    key, sub = jax.random.split(key)
    chosen, noise = jnp.where(jax.random.uniform(sub) < expert_prob, label, own), 0.0
  nxt, key, executed = fly_step(env, model, state, key, chosen, noise, plan=label)
  frame.update(label=label, executed=executed, collision=nxt.collided, reached=nxt.reached)
  return (nxt, memory, key), frame


def init_memories(env: Env, models, states, policy=None):
  """The per-world memories a recording starts from: () for the expert."""
  if policy is None:
    return ()
  return jax.vmap(lambda m, s: policy.init(env, m, s), in_axes=(env.model_in_axes(), 0))(
      models, states)


def make_chunk_fn(env: Env, num_steps: int, policy=None, expert_prob: float = 0.0):
  """jit(models, states, memories, keys) -> (states, memories, keys, frames with leading
  (W, num_steps)): recorded steps, the expert flying (the dataset) or `policy` (DAgger)."""

  def one_world(model, state, memory, key):
    (state, memory, key), frames = jax.lax.scan(
        functools.partial(_control_step, env, model, policy, expert_prob),
        (state, memory, key), None, length=num_steps)
    return state, memory, key, frames

  return jax.jit(jax.vmap(one_world, in_axes=(env.model_in_axes(), 0, 0, 0)))


class Policy(NamedTuple):
  """What flies a world: `init(env, model, state) -> carry`, then every control step
  `act(carry, env, model, state) -> (carry, action () int32)`. Per world (flights vmap it);
  the carry holds whatever the policy remembers (a learned one: its frame window)."""
  init: Callable
  act: Callable


def stateless(fn) -> Policy:
  """A Policy from `fn(env, state) -> action`, which remembers nothing of its own."""
  return Policy(init=lambda env, model, state: (),
                act=lambda carry, env, model, state: (carry, fn(env, state)))


EXPERT = stateless(expert.act)


def make_flight_fn(env: Env, num_steps: int, policy: Policy = EXPERT):
  """jit(models, states, keys, noise_prob) -> per-step outcomes (W, num_steps) of flights
  without stored frames.

  `policy` flies every world (the expert by default; `jaxnav.infer.policy` makes one of a
  trained model), with `noise_prob` of its actions replaced by random others (an
  argument, so every noise level runs the same compiled program). Nothing is rendered
  unless the policy does, so scoring an expert is cheap.
  """

  def one_world(model, state, key, noise_prob):
    def body(carry, _):
      state, memory, key = carry
      memory, chosen = policy.act(memory, env, model, state)
      nxt, key, action = fly_step(env, model, state, key, chosen, noise_prob)
      bird_hit = nxt.collided & (env.bird_clearance(nxt, nxt.data.qpos[:3]) < 0.0)
      return (nxt, memory, key), dict(action=action, collision=nxt.collided,
                                      bird_collision=bird_hit, reached=nxt.reached,
                                      pos=nxt.data.qpos[:3])

    start = (state, policy.init(env, model, state), key)
    return jax.lax.scan(body, start, None, length=num_steps)[1]

  return jax.jit(jax.vmap(one_world, in_axes=(env.model_in_axes(), 0, 0, None)))


def replay(env: Env, seed: int, episode: int, executed: jnp.ndarray):
  """Re-flies an episode from its seed with the stored executed actions.

  Returns the frames that the simulator produces, with the expert's label of each (the
  action it chooses from that state); they must equal the stored ones. The expert's memory
  is the action flown (`expert.memory = "flown"`).
  """
  _, model, state, _ = init_world(env, seed, jnp.int32(episode))

  def body(state, action):
    frame, label = record(env, model, state)
    return env.step(model, state, action), dict(frame, label=label)

  _, frames = jax.lax.scan(body, state, executed)
  return frames
