"""The training state (params, Adam state, step, dropout key), its optimizer, and its initialisation."""

from __future__ import annotations

from typing import Any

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


def make_optimizer(learning_rate: float, schedule: str = "constant",
                   total_steps: int | None = None) -> optax.GradientTransformation:
  """Adam at a constant rate, or cosine-decayed to 5% of it over total_steps.

  The schedule's position is a count in the optimizer state, so a resumed run goes on
  from where it stopped.
  """
  if schedule == "constant":
    return optax.adam(learning_rate)
  if schedule == "cosine":
    if not total_steps or total_steps < 1:
      raise ValueError("a cosine schedule needs total_steps >= 1")
    return optax.adam(optax.cosine_decay_schedule(learning_rate, total_steps, alpha=0.05))
  raise ValueError(f"unknown learning-rate schedule {schedule!r}; 'constant' or 'cosine'")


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
