"""The depth-sensor model: noise that grows with range as the sensor's does, lost returns at edges
and far away, reproducible from its key; used by training (augmentation) and by flights."""

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from conftest import init_world, tiny_config
from jaxnav import config as jconfig
from jaxnav import schema
from jaxnav.files import read_json
from jaxnav.render import noise


def sensor(**fields):
  s = jconfig.defaults().sensor
  return ml_collections.ConfigDict(dict(s.to_dict(), **fields))


def test_the_error_grows_as_the_sensor_says():
  key = jax.random.key(0)
  flat = jnp.full((200, 200), 2.0)
  for model, power in (("stereo", 2), ("tof", 1)):
    cfg = sensor(model=model, edge_dropout=0.0, far_dropout=0.0, quantum_at_1m_m=0.0)
    near = noise.corrupt(key, flat, cfg, 12.0)
    far = noise.corrupt(key, 2 * flat, cfg, 12.0)
    ratio = float(jnp.std(far - 4.0) / jnp.std(near - 2.0))
    assert ratio == pytest.approx(2.0 ** power, rel=0.1), (model, ratio)
    assert float(jnp.std(near - 2.0)) == pytest.approx(cfg.std_at_1m_m * 2.0 ** power, rel=0.1)
  ideal = noise.corrupt(key, flat, sensor(model="none"), 12.0)
  np.testing.assert_array_equal(ideal, flat)


def test_returns_are_lost_at_edges_and_far_away_and_nothing_is_invented():
  key = jax.random.key(1)
  depth = jnp.where(jnp.arange(64)[None, :] < 32, 2.0, 10.0) * jnp.ones((64, 1))
  depth = depth.at[:8].set(0.0)                              # no return rows stay no return
  out = np.asarray(noise.corrupt(key, depth, sensor(std_at_1m_m=0.0, quantum_at_1m_m=0.0), 12.0))
  assert (out[:8] == 0).all()
  edge = out[8:, 31:33]
  assert 0.2 < np.mean(edge == 0) < 0.8                      # edge_dropout 0.5 on both sides
  assert np.mean(out[8:, 40:] == 0) > 0.2                    # far (10 m of 12): some lost
  assert np.mean(out[9:, :24] == 0) == 0.0                   # near, flat, off the edges: all kept
  np.testing.assert_array_equal(out, noise.corrupt(key, depth, sensor(std_at_1m_m=0.0,
                                                                       quantum_at_1m_m=0.0), 12.0))
  mm = np.asarray(noise.corrupt_mm(key, jnp.asarray(np.full((8, 8), 3000, np.uint16)),
                                   sensor(), 12.0))
  assert mm.dtype == np.uint16 and abs(int(np.median(mm)) - 3000) < 300


@pytest.mark.slow
def test_a_noisy_training_run_and_noisy_flights_are_asked_for_by_config(tiny_dataset, tmp_path):
  from jaxnav.training import loop
  cfg = tiny_config()
  cfg.train.epochs, cfg.train.sensor_noise = 1, True
  wd = tmp_path / "noisy"
  wd.mkdir()
  (wd / "dataset").symlink_to(tiny_dataset, target_is_directory=True)   # the ideal dataset serves
  res = loop.train(cfg, wd, progress=False)
  assert np.isfinite(res["final"]["train/loss"])
  saved = schema.load((wd / "checkpoints" / "config.json").read_text())
  assert saved.train.sensor_noise and saved.sensor.model == "stereo"
  from jaxnav.rollout import closed_loop
  clean = closed_loop.fly(wd, "val", progress=False)
  noisy = closed_loop.fly(wd, "val", progress=False, sensor="stereo")
  assert noisy["sensor"] == "stereo" and clean["sensor"] == "none"
  for flown in (clean, noisy):          # each its own report: the stereo flight replaced none
    assert read_json(wd / "fly" / f"{flown['name']}.json")["sensor"] == flown["sensor"]
  assert noisy["name"] == "val-stereo" and clean["name"] == "val"
  assert noisy["flights"]["expert"]["action"].tolist() == clean["flights"]["expert"]["action"].tolist()
  # what the pilots saw: the run's sensor on the camera, a function of the state (reproducible)
  from jaxnav.render.camera import Camera
  from jaxnav.sim.env import Env
  env = Env(cfg)
  _, model, state, _ = init_world(env)
  def seen_by(sensor):                  # a new camera each time, jitted (eager renders crawl)
    return jax.jit(Camera(env, sensor).observe)(model, state).depth_m
  ideal = seen_by(None)
  seen = seen_by(closed_loop.sensor_config(saved, "stereo"))
  again = seen_by(closed_loop.sensor_config(saved, "stereo"))
  assert not np.array_equal(np.asarray(ideal), np.asarray(seen))
  np.testing.assert_array_equal(np.asarray(seen), np.asarray(again))
