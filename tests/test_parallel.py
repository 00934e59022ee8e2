"""Data parallelism on 2 virtual CPU devices: the losses and params of one device, the state
replicated, the batch split, indivisible batch sizes refused before any compute."""

import json
import os
import pathlib
import subprocess
import sys

import jax
import numpy as np
import pytest

from conftest import tiny_config
from jaxnav import config as jconfig
from jaxnav.training import parallel
from jaxnav.training.config import validate as validate_all

pytestmark = pytest.mark.slow   # whole runs and subprocesses: `pytest -m "not slow"` skips them

TESTS = pathlib.Path(__file__).resolve().parent

# Runs in a subprocess: the device count is fixed when JAX starts (XLA_FLAGS below).
TWO_DEVICES = r"""
import json, pathlib, sys
sys.path.insert(0, sys.argv[3])
import jax
import numpy as np
from conftest import tiny_config          # also points JAX at the tests' compile cache
from jaxnav import config as jconfig
from jaxnav import models
from jaxnav.data import dataset
from jaxnav.training import history, loop, parallel, splits
from jaxnav.training import step as tstep

data_dir, out = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
assert jax.device_count() == 2, jax.devices()
seen = {}
make_train_step = tstep.make_train_step

def spy(*args, **kwargs):                  # records what the loop hands its step
  step = make_train_step(*args, **kwargs)
  def run(state, data, idx):
    seen.setdefault(kwargs["mesh"] is not None, (step, data, idx))
    return step(state, data, idx)
  return run

tstep.make_train_step = spy

def train(name, **fields):
  wd = out / name
  wd.mkdir()
  (wd / "dataset").symlink_to(data_dir, target_is_directory=True)
  cfg = tiny_config()
  cfg.train.update(dict(epochs=1, **fields))
  res = loop.train(cfg, wd, progress=False)
  np.savez(out / f"{name}.npz", *[np.asarray(x) for x in jax.tree.leaves(res["state"].params)])
  return res, [{k: v for k, v in m.items() if not k.startswith("time/") and "per_s" not in k}
               for m in history.read_metrics(wd / history.METRICS_FILE)]

dp, dp_metrics = train("dp")
one, one_metrics = train("one", data_parallel=False)
step, data, idx = seen[True]
leaves = jax.tree.leaves(dp["state"])
facts = dict(
    metrics=dict(dp=dp_metrics, one=one_metrics),
    devices=[json.loads((out / n / loop.INFO_FILE).read_text())["devices"] for n in ("dp", "one")],
    state_replicated=all(x.sharding.is_fully_replicated and len(x.sharding.device_set) == 2
                         for x in leaves),
    state_same_on_each=all(np.array_equal(s.data, x.addressable_shards[0].data)
                           for x in leaves for s in x.addressable_shards),
    data_replicated=all(x.sharding.is_fully_replicated and len(x.sharding.device_set) == 2
                        for x in jax.tree.leaves(data)),
    idx_spec=[str(a) for a in idx.sharding.spec],
    idx_shards=[[s.device.id, list(s.data.shape)] for s in idx.addressable_shards],
    idx_shape=list(idx.shape),
    one_on_a_device=[len(x.sharding.device_set) for x in jax.tree.leaves(one["state"].params)],
    step_all_reduces="all-reduce" in step.lower(dp["state"], data, idx).compile().as_text())
cfg = splits.with_dataset(tiny_config(), dataset.manifest(data_dir))
model, mesh = models.build_model(cfg.model), parallel.data_mesh()
logits = []
for m in (mesh, None):                     # the same params through both predicts
  s = splits.load_splits(cfg, data_dir, dataset.manifest(data_dir)["action_names"], ("val",),
                       noisy_train=False, mesh=m)["val"]
  s.ends = s.ends[:41]                     # an odd count: the batch is padded to split evenly
  predict = tstep.make_predict(model, cfg.train.seq_len, mesh=m)
  params = one["state"].params if m is None else parallel.replicate(one["state"].params, m)
  logits.append(tstep.predict_split(predict, params, s, 256, m))
np.savez(out / "logits.npz", *logits)
for field, value in (("batch_size", 7), ("eval_batch_size", 255)):
  cfg = tiny_config()
  cfg.train[field] = value
  try:
    loop.train(cfg, out / f"bad-{field}", progress=False)
    facts[field] = None
  except jconfig.ConfigError as e:
    facts[field] = [str(e), (out / f"bad-{field}").exists()]
from jaxnav.pipelines import sweep         # a sweep refuses such a run before its first one starts
try:
  sweep.run_sweep(tiny_config(), [{}, {"train.batch_size": 7}], out / "bad-sweep", progress=False)
  facts["sweep"] = None
except jconfig.ConfigError as e:
  facts["sweep"] = [str(e), (out / "bad-sweep").exists()]
(out / "facts.json").write_text(json.dumps(facts))
"""


@pytest.fixture(scope="module")
def two_devices(tiny_dataset, tmp_path_factory):
  """What the tiny run did on 2 virtual CPU devices, data-parallel and not."""
  out = tmp_path_factory.mktemp("parallel")
  flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
  env = dict(os.environ, XLA_FLAGS=flags.strip(),
             PYTHONPATH=os.pathsep.join([str(TESTS.parent), os.environ.get("PYTHONPATH", "")]))
  r = subprocess.run([sys.executable, "-c", TWO_DEVICES, str(tiny_dataset), str(out), str(TESTS)],
                     env=env, capture_output=True, text=True, timeout=600)
  assert r.returncode == 0, r.stderr[-4000:]
  facts = json.loads((out / "facts.json").read_text())
  facts["params"] = {n: list(np.load(out / f"{n}.npz").values()) for n in ("dp", "one")}
  facts["logits"] = list(np.load(out / "logits.npz").values())
  return facts


def test_two_devices_train_like_one(two_devices):
  assert two_devices["devices"] == [2, 1]
  dp, one = two_devices["metrics"]["dp"], two_devices["metrics"]["one"]
  assert len(dp) == len(one) == 1 and dp[0].keys() == one[0].keys()
  for k in one[0]:
    np.testing.assert_allclose(dp[0][k], one[0][k], rtol=1e-5, atol=1e-6, err_msg=k)
  pa, pb = two_devices["params"]["dp"], two_devices["params"]["one"]
  assert len(pa) == len(pb) > 0
  for a, b in zip(pa, pb):
    assert a.shape == b.shape and a.dtype == b.dtype
    np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)


def test_predict_pads_an_odd_split_to_whole_device_batches(two_devices):
  dp, one = two_devices["logits"]
  assert dp.shape == one.shape and dp.shape[0] == 41
  np.testing.assert_allclose(dp, one, rtol=1e-5, atol=1e-5)


def test_state_is_replicated_and_the_batch_split(two_devices):
  assert two_devices["state_replicated"] and two_devices["state_same_on_each"]
  assert two_devices["data_replicated"]
  b = two_devices["idx_shape"][0]
  assert b == tiny_config().train.batch_size
  assert two_devices["idx_spec"] == [parallel.AXIS]
  assert sorted(two_devices["idx_shards"]) == [[0, [b // 2]], [1, [b // 2]]]
  assert two_devices["step_all_reduces"]                 # the gradients are summed across devices
  assert set(two_devices["one_on_a_device"]) == {1}      # data_parallel=False: one device


@pytest.mark.parametrize("field", ["batch_size", "eval_batch_size"])
def test_a_batch_size_that_does_not_split_is_refused_before_compute(two_devices, field):
  message, made_workdir = two_devices[field]
  assert f"train.{field}" in message and "divisible by the 2 devices" in message, message
  assert not made_workdir


def test_a_sweep_refuses_a_run_that_does_not_split_before_any_run_starts(two_devices):
  message, made_workdir = two_devices["sweep"]
  assert "sweep run {'train.batch_size': 7}" in message and "divisible by the 2 devices" in message
  assert not made_workdir


def test_check_batch_sizes_and_the_field():
  t = tiny_config().train
  parallel.check_batch_sizes(t, 1)
  parallel.check_batch_sizes(t, 4)                                   # 8 and 256
  with pytest.raises(jconfig.ConfigError, match=r"train.batch_size = 8: .* 3 devices"):
    parallel.check_batch_sizes(t, 3)
  cfg = tiny_config()
  with cfg.ignore_type():
    cfg.train.data_parallel = "yes"
  with pytest.raises(jconfig.ConfigError, match="train.data_parallel"):
    validate_all(cfg)
  assert parallel.data_mesh(False) is None
  assert parallel.data_mesh(devices=jax.devices()[:1]) is None
