"""The processes of one job on JAX's distributed runtime: who they are, who writes, and the syncs
between them, each with a timeout.

A command runs in one process unless a job of several is configured; every function here is
then the identity or does nothing, so one process computes and writes exactly what it always
did. A job of N processes runs the same command in each (`python -m jaxnav.train ...`);
`jaxnav.cli` calls `initialize` before anything touches JAX, from its flags or the
environment: JAX_COORDINATOR_ADDRESS (host:port of process 0), JAX_NUM_PROCESSES and
JAX_PROCESS_ID (what `python -m jaxnav.launch` sets), or an `srun` step (Slurm), which
`jax.distributed.initialize` reads itself. CPU collectives go through gloo, so a CPU job
really all-reduces across its processes.

In a job, process 0 writes the workdir's files (`files.atomic_write` skips them elsewhere);
the shards of a batch are written by the process that recorded it. The syncs: `barrier`,
`first` (process 0 does something, every process learns how it ended, its error included)
and `gather` (rows of every process, in process order). A process that fails posts its
error to the others (`fail`); a watchdog thread in every process stops it, naming the other,
as soon as another process failed or stopped sending heartbeats (killed; after
`heartbeat_timeout_s`), so a job never waits on a process that is gone.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import threading
import time

import jax
import numpy as np

from jaxnav import errors
from jaxnav.errors import DistributedError

PREFIX = "jaxnav"
HEARTBEAT_TIMEOUT_S = 100     # jax.distributed's default: a killed process is noticed after this
SYNC_TIMEOUT_S = 1800         # connecting, and any wait for the others at a sync
WATCH_EVERY_S = 0.5
_GONE_WAIT_S = 10.0           # a failing process 0 keeps the coordinator up this long for the others


@dataclasses.dataclass
class _Job:
  """This process's view of its job (set by `initialize`)."""
  sync_timeout_s: float = SYNC_TIMEOUT_S
  heartbeat_timeout_s: int = HEARTBEAT_TIMEOUT_S
  syncs: int = 0             # syncs so far: every process makes the same ones in the same order
  final: bool = False        # at the last sync: the others may leave any moment now
  ending: bool = False       # past it
  stopping: bool = False


_job = _Job()
_stop_lock = threading.Lock()


# ------------------------------------------------------------------ who


def count() -> int:
  """The number of processes of this job (1 without jax.distributed)."""
  return jax.process_count() if jax.distributed.is_initialized() else 1


def index() -> int:
  """This process's index in its job, 0 ... count() - 1."""
  return jax.process_index() if jax.distributed.is_initialized() else 0


def is_writer() -> bool:
  """Whether this process writes the workdir's files (process 0, or the only one)."""
  return index() == 0


def who() -> str:
  """'process i of N', for messages."""
  return f"process {index()} of {count()}"


def owned(num_items: int) -> range:
  """The items of `num_items` (batches, ...) this process does: i, i + N, i + 2N, ... (all
  of them in one process). Round-robin keeps the processes' shares within one item."""
  return range(index(), num_items, count())


# ------------------------------------------------------------------ start


def planned_processes(num_processes: int | None = None) -> int:
  """The number of processes a job is configured with: the flag, JAX_NUM_PROCESSES, or the
  tasks of the Slurm step this runs in (srun); 1 when none says more."""
  if num_processes:
    return num_processes
  for key in ("JAX_NUM_PROCESSES", "SLURM_STEP_NUM_TASKS"):
    value = os.environ.get(key, "").strip()
    if value:
      try:
        return int(value)
      except ValueError:
        raise DistributedError(f"{key}={value!r} is not a number of processes") from None
  return 1


def initialize(coordinator_address: str | None = None, num_processes: int | None = None,
               process_id: int | None = None, heartbeat_timeout_s: int = HEARTBEAT_TIMEOUT_S,
               sync_timeout_s: float = SYNC_TIMEOUT_S) -> bool:
  """Joins the job of several processes this one belongs to, if any (see the module
  docstring); returns False for a job of one, which starts nothing. Call before anything
  initializes JAX's backends. Arguments not given come from the environment; what neither
  gives (an srun step's coordinator, process id and local device) jax.distributed detects.
  DistributedError naming the coordinator when the job cannot be joined within
  sync_timeout_s."""
  n = planned_processes(num_processes)
  if n <= 1:
    return False
  env_id = os.environ.get("JAX_PROCESS_ID", "").strip()
  pid = process_id if process_id is not None else (int(env_id) if env_id else None)
  address = coordinator_address or os.environ.get("JAX_COORDINATOR_ADDRESS") or None
  _job.sync_timeout_s, _job.heartbeat_timeout_s = float(sync_timeout_s), int(heartbeat_timeout_s)
  # the CPU's cross-process collectives (jax 0.10's default; said, in case a later one's isn't)
  jax.config.update("jax_cpu_collectives_implementation", "gloo")
  try:
    jax.distributed.initialize(address, n, pid, initialization_timeout=int(sync_timeout_s),
                               heartbeat_timeout_seconds=int(heartbeat_timeout_s))
  except Exception as e:   # pylint: disable=broad-except  (XlaRuntimeError, ValueError, ...)
    where = f"the coordinator {address}" if address else "the job's coordinator"
    raise DistributedError(
        f"process {pid if pid is not None else '?'} of {n} could not join {where} within "
        f"{sync_timeout_s:.0f} s ({_first_line(e)}); start every process of the job (the same "
        "command with JAX_PROCESS_ID=0 ... N-1, or `python -m jaxnav.launch`), with "
        "JAX_COORDINATOR_ADDRESS naming a free port on the machine of process 0") from e
  threading.Thread(target=_watch, name="jaxnav-watchdog", daemon=True).start()
  return True


def finish() -> None:
  """The end of a command that went well: waits for the others to end theirs, then leaves
  the job (the others may leave as soon as this returns)."""
  if count() == 1:
    return
  _job.final = True     # a process past the barrier leaves the job: not a failure
  barrier("the end of the command")
  _job.ending = True
  jax.distributed.shutdown()


# ------------------------------------------------------------------ syncs


def _client():
  from jax._src import distributed as jax_distributed  # pylint: disable=import-outside-toplevel
  return jax_distributed.global_state.client   # the client multihost_utils and Orbax use


def _next_sync() -> int:
  _job.syncs += 1
  return _job.syncs


def _timeout_ms(timeout_s: float | None) -> int:
  return int(1000 * (_job.sync_timeout_s if timeout_s is None else timeout_s))


def barrier(name: str, timeout_s: float | None = None) -> None:
  """Waits until every process reached this barrier (no-op in one process); DistributedError
  naming the processes that did not come within timeout_s (default sync_timeout_s)."""
  if count() == 1:
    return
  seq, me, client = _next_sync(), index(), _client()
  client.key_value_set(f"{PREFIX}/at/{seq}/{me}", name)
  t0 = time.monotonic()
  try:
    client.wait_at_barrier(f"{PREFIX}-{seq}", _timeout_ms(timeout_s))
  except Exception as e:   # pylint: disable=broad-except  (DEADLINE_EXCEEDED, a task in error)
    absent = [i for i in range(count()) if _try_get(f"{PREFIX}/at/{seq}/{i}") is None]
    raise DistributedError(
        f"{who()} waited {time.monotonic() - t0:.0f} s at '{name}' (sync {seq}) for "
        f"{_processes(absent) if absent else 'the other processes'}, which did not come "
        f"(still working, stuck or stopped): {_first_line(e)}") from e


def first(name: str, fn, share: bool = True):
  """fn() on process 0 only, then its outcome on every process: its error raised (the same
  type and message), so the processes go on or stop together, or its value returned (on
  the others too with `share`: a small JSON value, None, a bool, a string; else None there).
  The others wait up to sync_timeout_s for it."""
  if count() == 1:
    return fn()
  seq, client = _next_sync(), _client()
  key = f"{PREFIX}/first/{seq}"
  if is_writer():
    try:
      value = fn()
    except BaseException as e:
      client.key_value_set(key, json.dumps(_error_record(e)))
      raise
    client.key_value_set(key, json.dumps(dict(value=value if share else None)))
    return value
  t0 = time.monotonic()
  try:
    outcome = json.loads(client.blocking_key_value_get(key, _timeout_ms(None)))
  except Exception as e:   # pylint: disable=broad-except
    raise DistributedError(
        f"{who()} waited {time.monotonic() - t0:.0f} s for process 0 to finish '{name}' (sync "
        f"{seq}): {_first_line(e)}") from e
  if "error" in outcome:
    raise _rebuilt(outcome)
  return outcome["value"]


def gather(rows: dict[str, np.ndarray], name: str) -> dict[str, np.ndarray]:
  """Every process's rows (arrays of one leading length per process, the same fields, dtypes
  and trailing shapes everywhere), concatenated in process order, on every process. A barrier
  first, so the collective only starts once every process is there."""
  if count() == 1:
    return rows
  from jax.experimental import multihost_utils  # pylint: disable=import-outside-toplevel
  barrier(name)
  keys = sorted(rows)
  lengths = multihost_utils.process_allgather(np.int64(len(rows[keys[0]])))   # (N,)
  most = int(lengths.max())
  padded = {k: np.concatenate([rows[k], np.zeros((most - len(rows[k]),) + rows[k].shape[1:],
                                                 rows[k].dtype)]) for k in keys}
  stacked = multihost_utils.process_allgather(padded)       # (N, most, ...) each
  return {k: np.concatenate([stacked[k][p, :int(lengths[p])] for p in range(len(lengths))])
          for k in keys}


# ------------------------------------------------------------------ failures


def _first_line(e: BaseException) -> str:
  text = str(e).strip()
  return text.splitlines()[0][:400] if text else type(e).__name__


def _processes(ids) -> str:
  ids = list(ids)
  return ("process " if len(ids) == 1 else "processes ") + ", ".join(map(str, ids))


def _error_record(e: BaseException) -> dict:
  if isinstance(e, OSError) and not isinstance(e, errors.UserError):
    return dict(error="OSError", errno=e.errno, strerror=e.strerror, filename=e.filename,
                message=str(e))
  if isinstance(e, errors.UserError):
    return dict(error=type(e).__name__, message=str(e))
  return dict(error="bug", message=f"{type(e).__name__}: {_first_line(e)}")


def _rebuilt(outcome: dict) -> BaseException:
  """The error process 0 posted, as this process raises it."""
  kind = outcome["error"]
  if kind == "OSError":
    if outcome.get("errno") is not None:
      return OSError(outcome["errno"], outcome["strerror"], outcome["filename"])
    return OSError(outcome["message"])
  cls = getattr(errors, kind, None)
  if isinstance(cls, type) and issubclass(cls, errors.UserError):
    return cls(outcome["message"])
  return DistributedError(f"process 0 of {count()} failed ({outcome['message']}); see its "
                          "traceback in its output")


def _try_get(key: str):
  try:
    return _client().key_value_try_get(key)
  except Exception:   # pylint: disable=broad-except  (NOT_FOUND)
    return None


def _failed_others(client, me: int) -> dict[int, str]:
  out = {}
  for key, message in client.key_value_dir_get(f"{PREFIX}/failed/"):
    i = int(key.rstrip("/").rsplit("/", 1)[1])
    if i != me:
      out[i] = message
  return out


def from_another_process(error: BaseException) -> bool:
  """Whether an exception out of JAX may come from another process of the job stopping (a
  collective that lost its peer, the coordinator gone): then `await_others` names it."""
  text = f"{type(error).__module__} {type(error).__name__} {error}"
  return count() > 1 and any(w in text for w in ("jaxlib", "Gloo", "NCCL", "UNAVAILABLE",
                                                 "coordination", "Connection reset"))


def await_others() -> None:
  """Gives the watchdog the time it needs to notice another process that failed or was
  killed (heartbeat_timeout_s, and a little) and stop this one naming it; returns if none."""
  deadline = time.monotonic() + _job.heartbeat_timeout_s + 5 * WATCH_EVERY_S + 2
  while time.monotonic() < deadline and not _job.stopping:
    time.sleep(WATCH_EVERY_S)
  while _job.stopping:     # the watchdog is ending this process
    time.sleep(WATCH_EVERY_S)


def fail(message: str) -> None:
  """This process failed (`message` printed already): tells the others, then ends at once
  (os._exit(1): a normal exit would wait for them in jax.distributed's shutdown). Process 0,
  which hosts the job's coordinator, first waits a little for the others to read it."""
  _stop(message, printed=True)


def _stop(message: str, printed: bool = False) -> None:
  with _stop_lock:          # the watchdog and the main thread may both get here
    if not _job.stopping:
      _job.stopping = True
      if not printed:
        print(f"error: {message}", file=sys.stderr)
      client, me = _client(), index()
      try:
        client.key_value_set(f"{PREFIX}/failed/{me}", message[:2000])
        deadline = time.monotonic() + (_GONE_WAIT_S if me == 0 else 0)
        while time.monotonic() < deadline and len(_failed_others(client, me)) < count() - 1:
          time.sleep(WATCH_EVERY_S)
      except Exception:   # pylint: disable=broad-except  (the coordinator is gone already)
        pass
      for stream in (sys.stdout, sys.stderr):
        try:
          stream.flush()
        except (OSError, ValueError):
          pass
      os._exit(1)


def _watch() -> None:
  """Stops this process, naming the other, when another process of the job posted a failure
  or stopped sending heartbeats, or the coordinator is gone."""
  client, me, n = _client(), index(), count()
  while not _job.ending:
    time.sleep(WATCH_EVERY_S)
    if _job.ending or _job.stopping:
      return
    try:
      failed = _failed_others(client, me)
      live = client.get_live_nodes(list(range(n)))
    except Exception as e:   # pylint: disable=broad-except
      if _job.ending:
        return
      _stop(f"{who()}: process 0, which hosts the job's coordinator, stopped answering "
            f"({_first_line(e)}); stopping this one too. Rerun the same command: it resumes")
      return
    if failed:
      i = min(failed)
      _stop(f"{who()}: process {i} failed ({failed[i]}); stopping this one too")
      return
    missing = sorted(set(range(n)) - set(live))
    if missing and not _job.final:
      _stop(f"{who()}: {_processes(missing)} stopped sending heartbeats for "
            f"{_job.heartbeat_timeout_s} s (killed, crashed or cut off); stopping this one "
            "too. Rerun the same command: it resumes")
      return
