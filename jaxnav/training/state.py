"""The training state (params, Adam state, step, dropout key), its optimizer, and its initialisation."""

from __future__ import annotations

from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from jaxnav import models

KEY_IMPL = "rbg"   # threefry init of a conv net compiles ~5x slower on CPU


class TrainState(flax.struct.PyTreeNode):
  params: Any
  opt_state: Any
  step: jax.Array          # () int32, optimizer steps taken
  rng: jax.Array           # raw key data (KEY_IMPL), split once per step for dropout


def make_key(seed: int) -> jax.Array:
  return jax.random.key(seed, impl=KEY_IMPL)


class ParamsAverage(NamedTuple):
  """The optimizer state of `params_average`: the moving average of the parameters."""
  params: Any


def params_average(decay: float) -> optax.GradientTransformation:
  """Keeps an exponential moving average of the parameters the updates lead to (decay per
  step; it starts at the initial parameters, so it needs no bias correction) and leaves the
  updates as they are. Last in a chain: it sees the updates that are applied. Being
  optimizer state, it is checkpointed and restored with it."""

  def init(params):
    return ParamsAverage(params=jax.tree.map(jnp.copy, params))   # its own buffers: donated

  def update(updates, state, params=None):
    if params is None:
      raise ValueError("params_average needs the params passed to update")
    avg = jax.tree.map(lambda a, p, u: decay * a + (1.0 - decay) * (p + u),
                       state.params, params, updates)
    return updates, ParamsAverage(params=avg)

  return optax.GradientTransformation(init, update)


def make_optimizer(learning_rate: float, schedule: str = "constant",
                   total_steps: int | None = None,
                   average_decay: float = 0.0) -> optax.GradientTransformation:
  """Adam at a constant rate, or cosine-decayed to 5% of it over total_steps; with
  `average_decay` > 0 it also keeps the parameters' moving average (`params_average`),
  which `evaluated_params` returns.

  The schedule's position is a count in the optimizer state, so a resumed run goes on
  from where it stopped.
  """
  if schedule == "constant":
    adam = optax.adam(learning_rate)
  elif schedule == "cosine":
    if not total_steps or total_steps < 1:
      raise ValueError("a cosine schedule needs total_steps >= 1")
    adam = optax.adam(optax.cosine_decay_schedule(learning_rate, total_steps, alpha=0.05))
  else:
    raise ValueError(f"unknown learning-rate schedule {schedule!r}; 'constant' or 'cosine'")
  return optax.chain(adam, params_average(average_decay)) if average_decay > 0 else adam


def evaluated_params(state: "TrainState"):
  """The parameters a run scores, keeps as its best and flies: the moving average where its
  optimizer keeps one (`make_optimizer(average_decay=...)`), else the trained ones."""
  last = state.opt_state[-1] if isinstance(state.opt_state, tuple) and state.opt_state else None
  return last.params if isinstance(last, ParamsAverage) else state.params


def init_params(model: models.DroneActionNet, seq_len: int, height: int, width: int, seed: int):
  """Model parameters from train.seed (the same seed always gives the same parameters)."""
  key = jax.random.fold_in(make_key(seed), 0)
  depth = jnp.zeros((1, seq_len, height, width, 1), jnp.float32)
  victim = jnp.zeros((1, seq_len, 4), jnp.float32)
  odometry = jnp.zeros((1, models.ODOMETRY_DIM), jnp.float32)
  clearance = _clearance(model, seq_len, jnp.zeros)
  return jax.jit(lambda k: model.init(k, depth, victim, odometry=odometry,
                                      clearance=clearance))(key)["params"]


def _clearance(model, seq_len: int, make):
  """The clearance input of one window of `seq_len` frames, made by make(shape, dtype); None
  where the model has none (`models.clearance_directions`)."""
  directions = models.clearance_directions(model.spec)
  return make((1, seq_len, directions), jnp.float32) if directions else None


def create_train_state(model, tx, seq_len: int, height: int, width: int, seed: int) -> TrainState:
  params = init_params(model, seq_len, height, width, seed)
  rng = jax.random.key_data(jax.random.fold_in(make_key(seed), 1))
  return TrainState(params=params, opt_state=tx.init(params), step=jnp.zeros((), jnp.int32),
                    rng=rng)


def abstract_params(model, seq_len: int, height: int, width: int):
  """Shapes/dtypes of the params pytree without computing it (for restoring checkpoints)."""
  depth = jax.ShapeDtypeStruct((1, seq_len, height, width, 1), jnp.float32)
  victim = jax.ShapeDtypeStruct((1, seq_len, 4), jnp.float32)
  odometry = jax.ShapeDtypeStruct((1, models.ODOMETRY_DIM), jnp.float32)
  clearance = _clearance(model, seq_len, jax.ShapeDtypeStruct)
  return jax.eval_shape(lambda k, d, v, o, c: model.init(k, d, v, odometry=o, clearance=c),
                        make_key(0), depth, victim, odometry, clearance)["params"]
