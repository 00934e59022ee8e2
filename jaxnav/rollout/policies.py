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
from jaxnav.render import memory, raycast, ring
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


def rules_action(env, obs, state, flown, clear=None) -> jax.Array:
  """() int32 the configured action nearest to the rules' command on `obs` (the frame seen
  from `state`), given the action flown last `flown` (-1: none) and, where the pilot
  remembers, the clearance forward, left, backward and right (`rules.command`)."""
  table = np.asarray(env.actions)
  prev = jnp.where(flown >= 0, jnp.asarray(table)[jnp.maximum(flown, 0)], jnp.zeros(4))
  return pilot.nearest_action(table, rules.command(env, obs, state.data.qpos[:3],
                                                   state.data.qpos[3:7], prev, clear))


def clearance(spec: memory.MemorySpec | None, camera: Camera, points, obs, state):
  """(points', clearance) of one more frame `obs` seen from `state`: the memory's
  (`render.memory.observe`, of the millimetres a dataset stores, so a flight and
  `memory.clearance_of_frames` of its recording agree) and the ring's (`obs.ring`), the
  nearer of the two in the ring's headings (`render.ring.nearer`). spec None: the points
  unchanged and the ring's clearance alone; no ring either: (points, None), a pilot that
  knows nothing beside the frame but what it flew."""
  remembered = None
  if spec is not None:
    depth_m = raycast.mm_to_depth(raycast.depth_to_mm(obs.depth_m))
    points, remembered = memory.observe(spec, camera.spec, points, depth_m, obs.cam_pos,
                                        obs.cam_mat, state.data.qpos[:3], state.data.qpos[3:7])
  return points, ring.nearer(remembered, obs.ring)


def cardinal(spec: memory.MemorySpec | None, clear):
  """The clearance forward, left, backward and right among the headings of `clearance`'s
  `clear`: the memory's four of its `spec.directions`, or the ring's (spec None)."""
  return ring.cardinal(clear) if clear is None or spec is None else clear[spec.rules_view()]


def rules_policy(camera: Camera, remember: memory.MemorySpec | None = None) -> Policy:
  """The rule-based pilot (`jaxnav.expert.rules`) flying what `camera` sees: each step it
  renders the frame and flies the configured action nearest to the rules' command; its carry
  is the action flown last (-1 at first) and, given `remember`, the points of the frames it
  saw (`render.memory`), whose clearance keeps it from backing or strafing into them, as
  the clearance of the camera's ring of range cameras does where it has one."""

  def init(params, env, model, state):
    return jnp.int32(-1), None if remember is None else memory.start(remember, camera.spec)

  def act(params, carry, env, model, state, obs=None):
    flown, points = carry
    obs = camera.observe(model, state) if obs is None else obs
    points, clear = clearance(remember, camera, points, obs, state)
    four = cardinal(remember, clear)
    action = rules_action(env, obs, state, flown, four)
    return (action, points), action

  return Policy(init=init, act=act, camera=camera)


@flax.struct.dataclass
class Memory:
  stream: streaming.StreamState   # batch 1: the cached features of the last T frames
  flown: jax.Array                # () int32, the action predicted (and flown) last; -1 at first
  points: Any = None              # render.memory.PointMemory of a model that remembers
  prior: Any = ()                 # the carry of its `Prior`


def learned_policy(model, params, seq_len: int, camera: Camera,
                   prior: Prior | None = None) -> Policy:
  """A trained `DroneActionNet` with `params` flying what `camera` sees: the argmax of its
  logits, or, given a `Prior`, of its log-probabilities plus the prior's bonus per action
  (e.g. `rules_prior`).

  The policy sees exactly what the dataset stores, computed the same way: the depth frame as
  uint16 millimetres through the model's input contract, the victim vector, the drone's
  odometry (`Env.odometry`) and the action it flew last (its own previous prediction: nobody
  else flies this drone). Its memory is the streaming state of `jaxnav.models.streaming`, so
  the first T-1 steps use a window padded with the first frame, as `predict` does. A model
  with `memory_frames > 0` also carries the points of the frames it saw (`render.memory`);
  one with `ring` reads the clearance of the camera's ring of range cameras (`clearance`).
  Flights with executed-action noise replace the action after the policy chose it, and the
  policy still remembers its own choice; fly it with noise 0 to score it.
  """
  step = streaming.make_step(model, "stream")
  spec = camera.spec
  remember = models.memory_spec(model.spec)

  def init(params, env, mj_model, state):
    return Memory(stream=streaming.init_state(model, params, "stream", seq_len, spec.height,
                                              spec.width, batch=1),
                  flown=jnp.int32(-1),
                  points=None if remember is None else memory.start(remember, spec),
                  prior=() if prior is None else prior.init())

  def act(params, carry, env, mj_model, state, obs=None):
    obs = camera.observe(mj_model, state) if obs is None else obs
    frame = model.depth01(raycast.depth_to_mm(obs.depth_m))
    points, clear = clearance(remember, camera, carry.points, obs, state)
    stream, logits = step(params, carry.stream, frame[None, :, :, None], obs.victim[None],
                          carry.flown[None], env.odometry(state)[None],
                          None if clear is None else clear[None])
    bonus_carry = carry.prior
    if prior is not None:
      four = cardinal(remember, clear)
      bonus_carry, bonus = prior.bonus(carry.prior, env, state, obs, carry.flown, four)
      logits = models.over_prior(logits, bonus[None])
    action = jnp.argmax(logits[0]).astype(jnp.int32)
    return Memory(stream=stream, flown=action, points=points, prior=bonus_carry), action

  return Policy(init=init, act=act, camera=camera, params=params)


class Prior(NamedTuple):
  """A bonus per action that `learned_policy` adds to its model's log-probabilities:
  `init() -> carry`, then every step `bonus(carry, env, state, obs, flown, clear) -> (carry,
  (A,) float32)`, from the frame `obs` seen from `state`, the action flown last `flown` (-1
  at first) and the clearance forward, left, backward and right, remembered or the ring's
  (None for a pilot with neither). The carry is what the prior remembers of the flight."""
  init: Callable
  bonus: Callable


def stateless_prior(fn: Callable) -> Prior:
  """A `Prior` from `fn(env, state, obs, flown, clear) -> (A,)`, which remembers nothing."""
  return Prior(init=lambda: (), bonus=lambda carry, *args: (carry, fn(*args)))


def rules_prior(weight: float) -> Prior:
  """`weight` added to the log-probability of the rules' action on the same frame (and the
  model's remembered clearance, where it has one), so the model flies the rules' choice
  unless it prefers another by more than `weight` nats (0: the model alone; large: the
  rules alone)."""
  return stateless_prior(lambda env, state, obs, flown, clear=None: weight * jax.nn.one_hot(
      rules_action(env, obs, state, flown, clear), len(env.actions)))


def when_stalled(prior: Prior, window_steps: int, progress_m: float,
                 new_victim_m: float = 1.0) -> Prior:
  """`prior`'s bonus only on the steps where the drone has not closed in on its victim by
  `progress_m` over the last `window_steps` steps (the length of the victim vector, which
  the pilot reads anyway), nothing on the others: e.g. the model alone while it makes
  headway, over the rules where it has stalled. The first `window_steps` steps of a flight,
  and of the search for each next victim (the vector's length growing by more than
  `new_victim_m` in one step), are never stalled. `prior`'s carry is kept every step."""
  if window_steps < 1:
    raise ValueError(f"window_steps = {window_steps}: must be at least 1")

  def init():
    return jnp.full((window_steps,), jnp.inf, jnp.float32), prior.init()

  def bonus(carry, env, state, obs, flown, clear=None):
    seen, inner = carry
    distance = obs.victim[-1].astype(jnp.float32)
    seen = jnp.where(distance > seen[-1] + new_victim_m, jnp.inf, seen)   # the next victim
    stalled = seen[0] - distance < progress_m                               # inf: not yet
    inner, given = prior.bonus(inner, env, state, obs, flown, clear)
    seen = jnp.concatenate([seen[1:], distance[None]])
    return (seen, inner), jnp.where(stalled, given, 0.0)

  return Prior(init=init, bonus=bonus)


VETO_NATS = 1e3   # what a vetoed action loses: more than any model prefers it by


def action_headings(table: np.ndarray) -> np.ndarray:
  """(A,) int32 which of the headings forward, left, backward, right (0-3) each action of a
  (A, 4) command table moves level toward; -1 for one without level motion (hover, climb,
  yaw)."""
  table = np.asarray(table, np.float64)
  moving = np.hypot(table[:, 0], table[:, 1]) > 0
  quarter = np.round(np.arctan2(table[:, 1], table[:, 0]) / (np.pi / 2)).astype(np.int64) % 4
  return np.where(moving, quarter, -1).astype(np.int32)


def clearance_veto(margin_m: float) -> Prior:
  """A `Prior` for `learned_policy`: `VETO_NATS` off every action that moves level toward
  scenery nearer than `margin_m` in the pilot's clearance forward, left, backward and right
  (the ring's, or a memory's): the veto the rules apply to their own steps back and sideways
  detours (`expert.backoff_m`), applied to the model. Nothing for a pilot with no clearance."""

  def veto(env, state, obs, flown, clear=None):
    if clear is None:
      return jnp.zeros(len(env.actions))
    heading = action_headings(env.actions)
    near = jnp.asarray(clear)[np.maximum(heading, 0)] < margin_m
    return jnp.where(jnp.asarray(heading >= 0) & near, -VETO_NATS, 0.0)

  return stateless_prior(veto)


def summed(*priors) -> Prior | None:
  """One `Prior` adding the bonuses of `priors` (those None left out; all None: None)."""
  given = [p for p in priors if p is not None]
  if not given:
    return None

  def bonus(carry, *args):
    out = [p.bonus(c, *args) for p, c in zip(given, carry)]
    return tuple(c for c, _ in out), sum(b for _, b in out)

  return Prior(init=lambda: tuple(p.init() for p in given), bonus=bonus)
