"""What flies a drone: the policy interface, and the expert, the rule-based pilot and a trained
model as policies.

A policy is per world (flights vmap it): `init(params, env, model, state) -> carry`, then
every control step `act(params, carry, env, model, state) -> (carry, action () int32)`. The
carry holds whatever the policy remembers: nothing for the expert, the action flown last for
the rules, the streaming state of the last T frames for a learned model. `params` are the
arrays it reads (a network's parameters): the compiled flights take them as an argument
rather than as constants, so one program flies every checkpoint of a model, and a DAgger
round's flights find the program of the round before in the compile cache.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import flax
import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import expert, models
from jaxnav.expert import pilot, rules
from jaxnav.models import streaming
from jaxnav.render import raycast
from jaxnav.render.camera import Camera


class Policy(NamedTuple):
  """What flies a world: `init(params, env, model, state) -> carry`, then every control step
  `act(params, carry, env, model, state, obs=None) -> (carry, action () int32)`, where obs is
  the camera's observation of that state when the caller rendered it already (else the
  policy renders what it needs). camera: what the policy sees with (None: it renders
  nothing). params: the pytree of arrays the policy reads, handed to init and act by whoever
  flies it (`()`: none)."""
  init: Callable
  act: Callable
  camera: Camera | None = None
  params: Any = ()


def stateless(fn) -> Policy:
  """A Policy from `fn(env, state) -> action`, which remembers nothing of its own."""
  return Policy(init=lambda params, env, model, state: (),
                act=lambda params, carry, env, model, state, obs=None: (carry, fn(env, state)))


EXPERT = stateless(expert.act)   # privileged: every obstacle and bird, its safety rollouts


def rules_action(env, obs, state, flown) -> jax.Array:
  """() int32 the configured action nearest to the rules' command on `obs` (the frame seen
  from `state`), given the action flown last `flown` (-1: none)."""
  table = np.asarray(env.actions)
  prev = jnp.where(flown >= 0, jnp.asarray(table)[jnp.maximum(flown, 0)], jnp.zeros(4))
  return pilot.nearest_action(table, rules.command(env, obs, state.data.qpos[:3],
                                                   state.data.qpos[3:7], prev))


def rules_policy(camera: Camera) -> Policy:
  """The rule-based pilot (`jaxnav.expert.rules`) flying what `camera` sees: each step it
  renders the frame and flies the configured action nearest to the rules' command; its carry
  is the action flown last (-1 at first)."""

  def act(params, flown, env, model, state, obs=None):
    obs = camera.observe(model, state) if obs is None else obs
    action = rules_action(env, obs, state, flown)
    return action, action

  return Policy(init=lambda params, env, model, state: jnp.int32(-1), act=act, camera=camera)


@flax.struct.dataclass
class Memory:
  stream: streaming.StreamState   # batch 1: the cached features of the last T frames
  flown: jax.Array                # () int32, the action predicted (and flown) last; -1 at first


def learned_policy(model, params, seq_len: int, camera: Camera,
                   prior: Callable | None = None) -> Policy:
  """A trained `DroneActionNet` with `params` flying what `camera` sees: the argmax of its
  logits, or, given `prior(env, state, obs, flown) -> (A,)`, of its log-probabilities plus
  that prior (a bonus per action from the frame `obs` of `state` and the action flown last
  `flown`, -1 at first; e.g. `rules_prior`).

  The policy sees exactly what the dataset stores, computed the same way: the depth frame as
  uint16 millimetres through the model's input contract, the victim vector, the drone's
  odometry (`Env.odometry`) and the action it flew last (its own previous prediction: nobody
  else flies this drone). Its memory is the streaming state of `jaxnav.models.streaming`, so
  the first T-1 steps use a window padded with the first frame, as `predict` does. Flights
  with executed-action noise replace the action after the policy chose it, and the policy
  still remembers its own choice; fly it with noise 0 to score it.
  """
  step = streaming.make_step(model, "stream")
  spec = camera.spec

  def init(params, env, mj_model, state):
    return Memory(stream=streaming.init_state(model, params, "stream", seq_len, spec.height,
                                              spec.width, batch=1),
                  flown=jnp.int32(-1))

  def act(params, memory, env, mj_model, state, obs=None):
    obs = camera.observe(mj_model, state) if obs is None else obs
    frame = model.depth01(raycast.depth_to_mm(obs.depth_m))
    stream, logits = step(params, memory.stream, frame[None, :, :, None], obs.victim[None],
                          memory.flown[None], env.odometry(state)[None])
    if prior is not None:
      logits = models.over_prior(logits, prior(env, state, obs, memory.flown)[None])
    action = jnp.argmax(logits[0]).astype(jnp.int32)
    return Memory(stream=stream, flown=action), action

  return Policy(init=init, act=act, camera=camera, params=params)


def rules_prior(weight: float) -> Callable:
  """A `prior` for `learned_policy`: `weight` added to the log-probability of the rules'
  action on the same frame, so the model flies the rules' choice unless it prefers another
  by more than `weight` nats (0: the model alone; large: the rules alone)."""

  def prior(env, state, obs, flown):
    return weight * jax.nn.one_hot(rules_action(env, obs, state, flown), len(env.actions))

  return prior
