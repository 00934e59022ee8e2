"""Data parallelism with `jax.sharding`: a 1-D ('data',) mesh, state replicated, batches split.

The train step is jitted with the state and the on-device split replicated on every device
and the batch (or its window-end indices) sharded along its leading axis; XLA's partitioner
then gathers and runs each device's share of the windows and all-reduces the loss and the
gradients, so the step computes the same global-batch mean as on one device (up to the
order of float sums). With one device (or train.data_parallel=False) there is no mesh and
the single-device code runs unchanged.

Several processes (`jaxnav.distributed`: `python -m jaxnav.launch`, an srun step, or the
JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID variables): every process runs
the same command, `jax.devices()` is then every process's devices and the mesh spans them
all. The helpers below build each global array from a host value that every process holds
identically (the dataset, the state from train.seed, the batch indices from (train.seed,
epoch)); each process fills only its own devices' shards (`put`), and gathers on the host
only its own devices' rows of a batch (`shard_rows`). The replicated outputs (loss, logits)
can be read on each. Tested with two CPU processes, whose all-reduces go through gloo.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import AxisType, Mesh, NamedSharding, PartitionSpec

from jaxnav.errors import ConfigError

AXIS = "data"


def data_mesh(enabled: bool = True, devices=None) -> Mesh | None:
  """The ('data',) mesh over devices (default: `jax.devices()`, all processes'), or None when
  disabled or there is only one device: callers then take the single-device path."""
  devices = list(jax.devices() if devices is None else devices)
  if not enabled or len(devices) == 1:
    return None
  return Mesh(np.asarray(devices), (AXIS,), axis_types=(AxisType.Auto,))


def num_devices(mesh: Mesh | None) -> int:
  return 1 if mesh is None else mesh.size


def replicated(mesh: Mesh) -> NamedSharding:
  return NamedSharding(mesh, PartitionSpec())


def batch_sharded(mesh: Mesh) -> NamedSharding:
  """Leading axis split over 'data', the rest whole: a batch's rows spread over the devices."""
  return NamedSharding(mesh, PartitionSpec(AXIS))


def put(x, sharding: NamedSharding) -> jax.Array:
  """The global array of host value x (the same on every process), each process filling
  only the shards of its own devices (works across hosts, unlike a plain device_put)."""
  x = np.asarray(x)
  return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])


def replicate(tree, mesh: Mesh | None):
  """Every leaf of tree (host or single-device arrays) whole on every device of the mesh
  (mesh None, one device: `jax.device_put`)."""
  if mesh is None:
    return jax.device_put(tree)
  return jax.tree.map(lambda x: put(x, replicated(mesh)), tree)


def shard_batch(tree, mesh: Mesh | None):
  """Every leaf of tree (a global batch, or its (B,) indices) split along its leading axis
  over the mesh (mesh None: whole on the one device)."""
  if mesh is None:
    return jax.tree.map(jnp.asarray, tree)
  return jax.tree.map(lambda x: put(x, batch_sharded(mesh)), tree)


def shard_rows(gather_rows, idx: np.ndarray, mesh: Mesh | None):
  """The batch of window ends idx, split along its rows over the mesh like `shard_batch`,
  where each process gathers only the rows of its own devices: gather_rows(idx[a:b]) -> a
  tree of host arrays of b - a rows (mesh None: the whole batch on the one device)."""
  if mesh is None:
    return jax.tree.map(jnp.asarray, gather_rows(idx))
  sharding = batch_sharded(mesh)
  rows = [index[0].indices(len(idx))[:2]
          for index in sharding.addressable_devices_indices_map((len(idx),)).values()]
  lo, hi = min(a for a, _ in rows), max(b for _, b in rows)
  local = gather_rows(idx[lo:hi])
  return jax.tree.map(
      lambda x: jax.make_array_from_callback(
          (len(idx),) + x.shape[1:], sharding,
          lambda index: x[(slice(index[0].indices(len(idx))[0] - lo,
                                 index[0].indices(len(idx))[1] - lo),) + index[1:]]),
      local)


def check_batch_sizes(train_cfg, devices: int) -> None:
  """Raises ConfigError naming each batch size a data-parallel step over devices cannot split."""
  if devices <= 1:
    return
  errors = [f"train.{f} = {train_cfg[f]!r}: must be divisible by the {devices} devices it is "
            f"split over (train.data_parallel=True); use a multiple of {devices} or "
            "train.data_parallel=False"
            for f in ("batch_size", "eval_batch_size") if train_cfg[f] % devices]
  if errors:
    raise ConfigError("invalid config:\n  " + "\n  ".join(errors))
