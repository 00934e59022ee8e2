"""Scripted experts that label every frame with the action the drone then flies.

`expert.policy` picks one: "pilot" (one manoeuvre at a time, intent explainable from the
camera and the victim vector; the default) or "planner" (sub-goal search around the drone
plus scored rollouts). Both are privileged for safety and deterministic.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxnav.expert import pilot, planner, route
from jaxnav.numerics import full_precision

POLICIES = {"pilot": pilot.scores, "planner": planner.scores}


@full_precision
def prepare(env, state):
  """The state with the expert's memory of its scene filled in (the route maps), once per
  episode after `Env.reset`; unchanged when the configured expert keeps none."""
  if not route.enabled(env.cfg):
    return state
  return state.replace(route=route.plan(env.cfg, state.obstacles, state.victims))


@full_precision
def prepare_batch(env, states, block: int = 32):
  """`prepare` for a batch of worlds, `block` worlds at a time: the map's clearance of
  every cell to every primitive is too big to vmap over thousands of worlds at once."""
  if not route.enabled(env.cfg):
    return states
  maps = jax.lax.map(lambda ov: route.plan(env.cfg, *ov), (states.obstacles, states.victims),
                     batch_size=block)
  return states.replace(route=maps)


@full_precision
def scores(env, state) -> jnp.ndarray:
  """(A,) the expert's score of every action from this state (higher is better; a predicted
  collision costs `expert.collision_penalty`)."""
  return POLICIES[env.cfg.expert.policy](env, state)


def label(scores_: jnp.ndarray) -> jnp.ndarray:
  """The expert's action (int32) of its scores: the argmax (first on ties)."""
  return jnp.argmax(scores_).astype(jnp.int32)


@full_precision
def act(env, state) -> jnp.ndarray:
  """The expert's action (int32) from this state."""
  return label(scores(env, state))


def remember(env, stepped, chosen: jnp.ndarray):
  """The state after a step with the expert's memory of it: `Env.step` records the action
  flown; with `expert.memory = "plan"` the expert remembers its own choice instead, so an
  executed-action perturbation does not turn into a manoeuvre it carries on with."""
  if env.cfg.expert.memory == "plan":
    return stepped.replace(prev_action=jnp.asarray(chosen, jnp.int32))
  return stepped


def perturb(key: jax.Array, label: jnp.ndarray, num_actions: int, prob: float) -> jnp.ndarray:
  """With probability `prob` a uniformly random *other* action, else the label."""
  k1, k2 = jax.random.split(key)
  other = (label + jax.random.randint(k2, (), 1, num_actions)) % num_actions
  return jnp.where(jax.random.uniform(k1) < prob, other, label).astype(jnp.int32)
