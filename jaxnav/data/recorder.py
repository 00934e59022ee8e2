"""Recorded flights: many worlds stepped in parallel, every frame stored with the expert's label.

The expert flies (a dataset) or any policy does while the expert labels (a DAgger round);
either way each frame holds what the camera saw and the expert's action from that exact
state. `replay` feeds stored executed actions back through the same simulator.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxnav import expert
from jaxnav.data import episodes
from jaxnav.render import raycast
from jaxnav.render.camera import Camera
from jaxnav.sim.env import Env, EnvState


def record(env: Env, camera: Camera, model, state: EnvState, obs=None) -> tuple[dict, jnp.ndarray]:
  """The stored fields of the current frame (before the action; the expert's score of every
  action among them; the ring's clearance `ring` where the camera has one), and the
  expert's label. obs: the camera's observation of this state
  where it was rendered already."""
  obs = camera.observe(model, state) if obs is None else obs
  scores = expert.scores(env, state)
  data = state.data
  frame = dict(
      depth_mm=raycast.depth_to_mm(obs.depth_m), victim=obs.victim,
      pos=data.qpos[:3], quat=data.qpos[3:7], vel=data.qvel[:3], ang_vel=data.qvel[3:6],
      cam_pos=obs.cam_pos, cam_mat=obs.cam_mat.reshape(9), birds=state.birds.pos,
      victim_index=state.victim_index, alive=state.alive, step=state.step,
      scores=scores.astype(jnp.float32), render_overflow=obs.overflow)
  if obs.ring is not None:   # the ring's clearance: what the frame cannot give back later
    frame["ring"] = obs.ring.astype(jnp.float32)
    frame["ring_overflow"] = obs.ring_overflow
  return frame, expert.label(scores)


def fly_step(env: Env, model, state: EnvState, key, chosen, noise_prob, plan=None):
  """One control step of the chosen action, replaced by a random other one with probability
  noise_prob: (next state with the expert's memory of the step, key, the action flown).
  plan: what the expert would have flown (its memory with `expert.memory = "plan"`); the
  chosen action when None."""
  key, sub = jax.random.split(key)
  executed = expert.perturb(sub, chosen, env.actions.shape[0], noise_prob)
  stepped = env.step(model, state, executed)
  return expert.remember(env, stepped, chosen if plan is None else plan), key, executed


def _control_step(env: Env, camera: Camera, model, policy, params, expert_prob, carry, _):
  """One recorded step. Without a policy the expert flies its label with the config's
  executed-action noise (the dataset); with one, the policy flies (the expert's label with
  probability expert_prob instead) and the expert only labels (DAgger)."""
  state, memory, key = carry
  obs = camera.observe(model, state)        # rendered once: stored, and what a policy sees
  frame, label = record(env, camera, model, state, obs)
  if policy is None:
    chosen, noise = label, env.cfg.expert.action_noise_prob
  else:
    memory, own = policy.act(params, memory, env, model, state, obs)
    key, sub = jax.random.split(key)
    chosen, noise = jnp.where(jax.random.uniform(sub) < expert_prob, label, own), 0.0
  nxt, key, executed = fly_step(env, model, state, key, chosen, noise, plan=label)
  frame.update(label=label, executed=executed, collision=nxt.collided, reached=nxt.reached)
  return (nxt, memory, key), frame


def init_memories(env: Env, models, states, policy=None):
  """The per-world memories a recording starts from: () for the expert."""
  if policy is None:
    return ()
  return jax.vmap(lambda m, s: policy.init(policy.params, env, m, s),
                  in_axes=(env.model_in_axes(), 0))(models, states)


def make_chunk_fn(env: Env, camera: Camera, num_steps: int, policy=None,
                  expert_prob: float = 0.0):
  """(models, states, memories, keys) -> (states, memories, keys, frames with leading
  (W, num_steps)): recorded steps, the expert flying (the dataset) or `policy` (DAgger; a
  `jaxnav.rollout.policies.Policy`, whose params the jitted program takes as an argument)."""

  def one_world(params, model, state, memory, key):
    (state, memory, key), frames = jax.lax.scan(
        functools.partial(_control_step, env, camera, model, policy, params, expert_prob),
        (state, memory, key), None, length=num_steps)
    return state, memory, key, frames

  chunk = jax.jit(jax.vmap(one_world, in_axes=(None, env.model_in_axes(), 0, 0, 0)))
  return functools.partial(chunk, () if policy is None else policy.params)


def replay(env: Env, camera: Camera, seed: int, episode: int, executed: jnp.ndarray):
  """Re-flies an episode from its seed with the stored executed actions.

  Returns the frames that the simulator produces, with the expert's label of each (the
  action it chooses from that state); they must equal the stored ones. The expert's memory
  is the action flown (`expert.memory = "flown"`).
  """
  _, model, state, _ = episodes.init_world(env, seed, jnp.int32(episode))

  def body(state, action):
    frame, label = record(env, camera, model, state)
    return env.step(model, state, action), dict(frame, label=label)

  _, frames = jax.lax.scan(body, state, executed)
  return frames
