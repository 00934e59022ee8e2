"""Recompile guards: the jitted train step, the renderer and the flight step each trace once,
however many calls follow with new values of the same shapes."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import spheres, tiny_config
from jaxnav import models
from jaxnav.data import dataset, episodes
from jaxnav.render import raycast
from jaxnav.render.camera import Camera, spec_of
from jaxnav.rollout import flights, policies
from jaxnav.sim.env import Env
from jaxnav.training import state as tstate
from jaxnav.training import step as step_
from jaxnav.training import windows


def counting(fn, counter: dict):
  """fn, counting how often it is traced (a Python side effect runs only while tracing)."""
  @functools.wraps(fn)
  def wrapped(*args, **kwargs):
    counter["traces"] += 1
    return fn(*args, **kwargs)
  return wrapped


def test_the_train_step_traces_once(tiny_dataset, monkeypatch):
  counter = {"traces": 0}
  monkeypatch.setattr(step_, "train_step", counting(step_.train_step, counter))
  cfg = tiny_config()
  s = windows.Split(dataset.load_split(tiny_dataset, "train"), cfg.train.seq_len)
  cfg.model.num_actions = 9
  model = models.build_model(cfg.model)
  tx = tstate.make_optimizer(1e-3)
  state = tstate.create_train_state(model, tx, cfg.train.seq_len, 32, 32, seed=0)
  step = step_.make_train_step(model, tx, step_.StepConfig(cfg.train.seq_len))
  for k in range(3):                                         # other windows each call
    state, _ = step(state, s.data, jnp.asarray(s.ends[8 * k:8 * k + 8]))
  assert counter["traces"] == 1


def test_the_renderer_traces_once_per_camera(monkeypatch):
  counter = {"traces": 0}
  monkeypatch.setattr(raycast, "_render", counting(raycast._render, counter))
  spec = spec_of(tiny_config().camera)
  render = jax.jit(lambda p, c, m: raycast.render_depth_batch(p, c, m, spec))
  prims = jax.tree.map(lambda x: jnp.stack([x, x]), spheres([[4.0, 0.0, 2.0]], 0.5))
  for k in range(3):
    pos = jnp.array([[0.0, 0.1 * k, 2.0], [0.2, 0.0, 2.0 + 0.1 * k]])
    jax.block_until_ready(render(prims, pos, jnp.tile(jnp.eye(3), (2, 1, 1))))
  assert counter["traces"] <= 1                              # the vmapped body, traced once


@pytest.mark.slow
def test_the_flight_step_traces_once(monkeypatch):
  cfg = tiny_config()
  env = Env(cfg)
  counter = {"traces": 0}
  pilot = policies.rules_policy(Camera(env))
  pilot = pilot._replace(act=counting(pilot.act, counter))
  fly = flights.make_flight_fn(env, 4, pilot)
  init = jax.jit(lambda ids: episodes.init_batch(env, cfg.seed, ids))
  for first in (0, 2):                                       # two batches of other scenes
    models_, states, keys = init(jnp.arange(first, first + 2, dtype=jnp.int32))
    out = fly(models_, states, keys, 0.0)
    assert np.asarray(out["action"]).shape == (2, 4)
  assert counter["traces"] == 1


def test_one_flight_program_flies_every_checkpoint():
  """A trained model's flights take its parameters as an argument, not as constants: the
  programs of two checkpoints are one program (a DAgger round's flights, `fly` after `train`,
  find it in the compile cache)."""
  cfg = tiny_config()
  env = Env(cfg)
  model = models.build_model(cfg.model)
  t, h, w = cfg.train.seq_len, cfg.camera.height, cfg.camera.width
  init = jax.jit(lambda ids: episodes.init_batch(env, cfg.seed, ids))
  batch = init(jnp.arange(2, dtype=jnp.int32))
  texts = []
  for seed in (0, 1):
    params = tstate.init_params(model, t, h, w, seed=seed)
    fly = flights.make_flight_fn(env, 2, policies.learned_policy(model, params, t, Camera(env)))
    texts.append(fly.func.lower(*fly.args, *batch, 0.0).as_text())
  assert texts[0] == texts[1]
