"""A job of N processes on this machine: `python -m jaxnav.launch --processes=2 -- COMMAND ARGS`.

  python -m jaxnav.launch --processes=2 -- train --config=configs/default.py --workdir=runs/two
  python -m jaxnav.launch --processes=2 -- dagger --config=configs/default.py --workdir=runs/two

Each process runs `python -m jaxnav.COMMAND ARGS` unchanged, with JAX_COORDINATOR_ADDRESS (a
free port on 127.0.0.1), JAX_NUM_PROCESSES and JAX_PROCESS_ID set: `jax.distributed` joins
them into one job (`jaxnav.distributed`; on the CPU one device per process, the collectives
through gloo). For tests and laptops; on a cluster srun starts the processes instead
(README, "More than one machine").

Process 0 prints; every process's errors reach stderr. When a process fails or is killed,
the launcher names it and waits up to --grace_s for the others to stop on their own (they
do, naming it), then ends those left. Exit status: 0 when every process succeeded, else the
first failure's (128 + the signal for a killed process).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

from absl import flags

from jaxnav import cli

_PROCESSES = flags.DEFINE_integer("processes", 2, "Processes of the job.", lower_bound=1)
_PORT = flags.DEFINE_integer("port", 0, "The coordinator's port on 127.0.0.1 (0: a free one).",
                             lower_bound=0)
_GRACE_S = flags.DEFINE_float("grace_s", 150.0, "After a process failed, how long the others "
                              "have to stop on their own (a killed one is noticed after the "
                              "command's --heartbeat_timeout_s, 100 s) before they are ended.")


def free_port() -> int:
  with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


def job_env(i: int, processes: int, port: int, env=None) -> dict[str, str]:
  """The environment of process i of a job of `processes` on this machine."""
  return dict(os.environ if env is None else env, JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}",
              JAX_NUM_PROCESSES=str(processes), JAX_PROCESS_ID=str(i))


def _ended(rc: int) -> str:
  if rc < 0:
    try:
      return f"was killed by {signal.Signals(-rc).name}"
    except ValueError:
      return f"was killed by signal {-rc}"
  return f"exited with status {rc}"


def launch(command: list[str], processes: int, port: int = 0, grace_s: float = 150.0,
           env=None) -> int:
  """Runs `python -m jaxnav.<command[0]> <command[1:]>` as a job of `processes` processes on
  this machine; returns the job's exit status (see the module docstring)."""
  port = port or free_port()
  args = [sys.executable, "-m", f"jaxnav.{command[0]}", *command[1:]]
  procs = [subprocess.Popen(args, env=job_env(i, processes, port, env))  # pylint: disable=consider-using-with
           for i in range(processes)]

  def forward(signum, _frame):
    for p in procs:
      if p.poll() is None:
        p.send_signal(signum)

  old = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
  status, failed_at = 0, None
  try:
    while any(p.poll() is None for p in procs):
      for i, p in enumerate(procs):
        rc = p.poll()
        if rc not in (None, 0) and failed_at is None:
          failed_at, status = time.monotonic(), (128 - rc if rc < 0 else rc)
          left = [j for j, q in enumerate(procs) if q.poll() is None]
          print(f"launch: process {i} of {processes} (pid {p.pid}) {_ended(rc)}"
                + (f"; waiting up to {grace_s:.0f} s for process(es) "
                   f"{', '.join(map(str, left))} to stop" if left else ""),
                file=sys.stderr, flush=True)
      if failed_at is not None and time.monotonic() - failed_at > grace_s:
        left = [j for j, q in enumerate(procs) if q.poll() is None]
        print(f"launch: process(es) {', '.join(map(str, left))} still running {grace_s:.0f} s "
              "later: ending them", file=sys.stderr, flush=True)
        for j in left:
          procs[j].terminate()
        deadline = time.monotonic() + 10
        for j in left:
          try:
            procs[j].wait(max(deadline - time.monotonic(), 0.1))
          except subprocess.TimeoutExpired:
            procs[j].kill()
        break
      time.sleep(0.1)
  finally:
    for s, handler in old.items():
      signal.signal(s, handler)
  for p in procs:
    p.wait()
  if failed_at is None:   # a process may fail last, with none left to wait for
    for p in procs:
      if p.returncode:
        return 128 - p.returncode if p.returncode < 0 else p.returncode
  return status


def main(argv):
  if len(argv) < 2:
    raise cli.app.UsageError("give the command after --, e.g. "
                             "`python -m jaxnav.launch --processes=2 -- train --config=...`")
  sys.exit(launch(argv[1:], _PROCESSES.value, _PORT.value, _GRACE_S.value))


if __name__ == "__main__":
  cli.run(main)
