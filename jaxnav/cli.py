"""What every command-line entry point shares: absl flags, `--config=FILE` with `--config.x.y=v`
overrides, and one handler that turns a user's mistake into one `error: ...` line.

An entry point defines its flags, then calls `cli.run(main)`; `main(argv)` does the work.
Flag errors, config errors (an unknown field, with the nearest name; an impossible value),
damaged or missing files (`jaxnav.errors.UserError`) and OS errors (a missing path, a file
where a folder should be, a read-only or full disk) print one line naming the thing and exit
with status 1. Anything else is a bug and keeps its traceback.

Compiled programs persist in a folder (`compile_cache`, default `~/.cache/jaxnav/jit`;
`JAXNAV_JIT_CACHE` names another, empty turns it off), so a command that compiles what an
earlier one did (another DAgger round of the same model, `evaluate` after `train`, the same
config again) loads the program instead of compiling it again. A damaged entry is compiled
again (JAX checks each one as it reads it).

Several processes (`jaxnav.distributed`): `train`, `generate`, `dagger` and `fly` run as one
job of N processes when the flags below or the environment (JAX_COORDINATOR_ADDRESS,
JAX_NUM_PROCESSES, JAX_PROCESS_ID; an srun step) say so, every process running the same
command; the others refuse such a job. The job is joined before anything touches JAX. Only
process 0 prints to stdout; every process's errors go to stderr, naming the process, and a
process that fails stops the others.
"""

from __future__ import annotations

import difflib
import errno
import os
import pathlib
import sys
import traceback
from typing import Callable

import jax
import ml_collections
from absl import app, flags, logging
from ml_collections import config_flags

from jaxnav import config as jconfig
from jaxnav import distributed
from jaxnav.errors import ConfigError, UserError
from jaxnav.files import writable_folder

FLAGS = flags.FLAGS

# A job of several processes (jax.distributed); every command has these, four use them.
_NUM_PROCESSES = flags.DEFINE_integer(
    "num_processes", None, "Processes of this job (default: JAX_NUM_PROCESSES, the tasks of "
    "the srun step it runs in, else 1).", lower_bound=1)
_PROCESS_ID = flags.DEFINE_integer(
    "process_id", None, "This process's index in the job, 0 ... N-1 (default: "
    "JAX_PROCESS_ID, or the srun task's).", lower_bound=0)
_COORDINATOR = flags.DEFINE_string(
    "coordinator_address", None, "host:port where process 0 serves the job's coordinator "
    "(default: JAX_COORDINATOR_ADDRESS, or the srun step's first node).")
_HEARTBEAT_S = flags.DEFINE_integer(
    "heartbeat_timeout_s", distributed.HEARTBEAT_TIMEOUT_S, "A process of the job that sends "
    "no heartbeat for this long (killed) stops the others.", lower_bound=1)
_SYNC_S = flags.DEFINE_integer(
    "sync_timeout_s", distributed.SYNC_TIMEOUT_S, "The longest a process of the job waits to "
    "join it, or for the others at a sync, before it stops naming them.", lower_bound=1)


CONFIGS = pathlib.Path(__file__).resolve().parents[1] / "configs"   # in a source checkout
COMPILE_CACHE_MIN_S = 1.0   # programs that compile faster than this are not worth a file


def compile_cache_folder(environ=os.environ) -> str | None:
  """The folder of the persistent compilation cache: $JAXNAV_JIT_CACHE, default
  $XDG_CACHE_HOME/jaxnav/jit, else ~/.cache/jaxnav/jit, made if missing. None when turned off
  (JAXNAV_JIT_CACHE set empty) or when it cannot be made or written there, which is said on
  stderr (it costs only the compiles)."""
  home = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
  folder = environ.get("JAXNAV_JIT_CACHE", os.path.join(home, "jaxnav", "jit"))
  if not folder:
    return None
  try:
    writable_folder(folder, "JAXNAV_JIT_CACHE")
  except (UserError, OSError) as e:
    print(f"note: no compile cache ({describe(e)}); set JAXNAV_JIT_CACHE to a writable folder, "
          "or empty to turn it off", file=sys.stderr)
    return None
  return folder


def compile_cache() -> None:
  """Points JAX's persistent compilation cache at `compile_cache_folder()` unless a folder
  is set already (JAX_COMPILATION_CACHE_DIR, or a test's)."""
  folder = None if jax.config.jax_compilation_cache_dir else compile_cache_folder()
  if folder is not None:
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", COMPILE_CACHE_MIN_S)


def define_config(default: str | None = None, required: bool = True):
  """The `--config=configs/<name>.py` flag (with `--config.x.y=v` overrides, typos refused).
  A default `configs/<name>.py` is the checkout's own file, wherever the command runs from."""
  if default is not None and not pathlib.Path(default).is_absolute():
    shipped = CONFIGS / pathlib.Path(default).relative_to("configs")
    default = str(shipped) if shipped.is_file() else default
  flag = config_flags.DEFINE_config_file(
      "config", default, "Config file (configs/<name>.py); override fields with "
      "--config.<section>.<field>=<value>.", lock_config=True)
  if required and default is None:
    flags.mark_flag_as_required("config")
  return flag


def config_value(flag, reads=None) -> ml_collections.ConfigDict:
  """The parsed config, validated whole before any compute (every field; the cross-field
  checks of the sections the command `reads`, default all)."""
  return jconfig.validate(flag.value, reads)


def config_file() -> str:
  """The --config file as given."""
  return config_flags.get_config_filename(FLAGS["config"])


def overrides() -> list[str]:
  """The `--config.x.y=v` overrides on the command line, as given."""
  return [a for a in sys.argv[1:] if a.startswith("--config.")]


class _NumbersParser(flags.ListParser):
  """A comma-separated list of ints (or floats); anything else is a flag error when the flags
  are parsed, before any compute."""

  def __init__(self, kind: type):
    super().__init__()
    self.kind = kind

  def parse(self, argument):
    values = super().parse(argument)
    try:
      return [self.kind(v) for v in values]
    except (TypeError, ValueError):
      raise ValueError(f"expected {'integers' if self.kind is int else 'numbers'} separated by "
                       "commas") from None


def define_numbers(name: str, default: list | None, help_text: str, kind: type = int):
  """A `--name=1,2,3` flag whose value is a list of `kind` (`--name=16,many` is refused by name
  when the flags are parsed)."""
  return flags.DEFINE(_NumbersParser(kind), name, default, help_text,
                      serializer=flags.CsvListSerializer(","))


def unknown_override(argv: list[str], error: BaseException) -> str:
  """One line naming the `--config.x.y=v` override(s) whose field the config lacks, with the
  nearest known field (config_flags raises a KeyError whose text is an escaped repr)."""
  known = [s.path(f.name) for s in jconfig.SECTIONS for f in s.fields]
  lines = []
  for arg in argv[1:]:
    if not arg.startswith("--config."):
      continue
    name = arg[len("--config."):].split("=", 1)[0]
    if name in known or name.startswith("sim.actions."):
      continue
    near = difflib.get_close_matches(name, known, n=1)
    lines.append(f"{arg}: unknown config field '{name}'"
                 + (f" (did you mean '{near[0]}'?)" if near else ""))
  if lines:
    return "; ".join(lines)
  text = str(error.args[0] if error.args else error)
  return ("an override names no config field: "
          + text.encode().decode("unicode_escape").replace("\n", " "))


_A_CONFIG = "pass a config file, such as --config=configs/default.py"


def check_config_file(argv: list[str]) -> None:
  """ConfigError naming the --config file when it is missing or a folder (config_flags would
  say so in four lines, or only when the config is first read)."""
  if "config" not in FLAGS:
    return
  for i, arg in enumerate(argv[1:], 1):
    if arg.startswith("--config="):
      value = arg.split("=", 1)[1]
    elif arg == "--config" and i + 1 < len(argv):
      value = argv[i + 1]
    else:
      continue
    path = value.split(":", 1)[0]      # config_flags passes what follows ':' to get_config
    if os.path.isdir(path):
      raise ConfigError(f"--config={value}: '{path}' is a folder; {_A_CONFIG}")
    if not os.path.isfile(path):
      raise ConfigError(f"--config={value}: no such file '{path}'; {_A_CONFIG}")
    return
  default = FLAGS["config"].default_as_str
  path = default.strip("'\"") if default else None
  if path and not os.path.isfile(path):
    raise ConfigError(f"--config defaults to '{path}', which is not here; run from the "
                      f"repository root or {_A_CONFIG}")


def parse_flags(argv: list[str]) -> list[str]:
  """absl's flag parsing; a bad flag, a config file that does not load or an override of an
  unknown field is one line on stderr and exit status 1, not a traceback."""
  try:
    check_config_file(argv)
    return FLAGS(argv)
  except flags.Error as e:
    message = str(e)
    print(f"error: {message}\nPass --helpshort or --helpfull to see help on flags.",
          file=sys.stderr)
  except SyntaxError as e:             # in the --config file
    print(f"error: --config file '{e.filename}', line {e.lineno}: {e.msg}; fix it, or "
          f"{_A_CONFIG}", file=sys.stderr)
  except (KeyError, AttributeError) as e:
    if isinstance(e, AttributeError) and "get_config" in str(e):
      print(f"error: the --config file defines no get_config() function; {_A_CONFIG}",
            file=sys.stderr)
    else:
      print(f"error: {unknown_override(argv, e)}", file=sys.stderr)
  except (ConfigError, OSError) as e:
    print(f"error: {describe(e)}", file=sys.stderr)
  sys.exit(1)


def describe(error: BaseException) -> str:
  """The line a user reads for a user error or an OS error."""
  if isinstance(error, OSError) and not isinstance(error, UserError):
    where = f" '{error.filename}'" if getattr(error, "filename", None) else ""
    what = error.strerror or str(error)
    fix = {errno.ENOSPC: "free some space and rerun the same command: it resumes",
           errno.EROFS: "choose a writable --workdir or --out",
           errno.EACCES: "choose a folder you may write to, or fix its permissions",
           errno.ENOTDIR: "a file stands where a folder is needed; choose another path",
           errno.EISDIR: "a folder stands where a file is needed; choose another path",
           errno.ENOENT: "check the path"}.get(error.errno)
    return f"{what}{where}" + (f"; {fix}" if fix else "")
  return str(error)


def run_cli(fn: Callable[[], object]) -> int:
  """Runs fn(); a user error or an OS error is printed as 'error: ...', status 1. In a job of
  several processes the line names this process, and the others are told to stop
  (`distributed.fail`: this process ends at once)."""
  try:
    fn()
  except (UserError, OSError) as e:
    line = describe(e) if distributed.count() == 1 else f"{distributed.who()}: {describe(e)}"
    print(f"error: {line}", file=sys.stderr)
    if distributed.count() > 1:
      distributed.fail(line)
    return 1
  return 0


def join_job(command: str, several: bool) -> None:
  """Joins the job of several processes this one is started in, if any (`distributed`), from
  the flags or the environment; ConfigError when `command` runs in one process only. Only
  process 0 of a job prints to stdout from here on."""
  n = distributed.planned_processes(_NUM_PROCESSES.value)
  if n > 1 and not several:
    raise ConfigError(f"`{command}` runs in one process; this one was started as one of a job "
                      f"of {n} (jaxnav.launch, srun, JAX_NUM_PROCESSES or --num_processes): "
                      "only train, generate, dagger, fly and `benchmark train` run as a job")
  if distributed.initialize(_COORDINATOR.value, _NUM_PROCESSES.value, _PROCESS_ID.value,
                            _HEARTBEAT_S.value, _SYNC_S.value) and not distributed.is_writer():
    sys.stdout = open(os.devnull, "w")   # pylint: disable=consider-using-with


def run(main: Callable[[list[str]], object], processes: bool = False) -> None:
  """The entry point: parses the flags, runs main(argv) through `run_cli`, exits with its status.
  Positional arguments that main does not take are refused. processes: the command may run
  as a job of several processes (`join_job`); it then ends when every process is done."""

  def wrapped(argv):
    logging.set_verbosity(logging.WARNING)   # Orbax logs every file it writes at INFO
    compile_cache()
    status = run_cli(lambda: join_job(_command_name(), processes))
    if status:
      sys.exit(status)
    try:
      status = run_cli(lambda: main(argv)) or run_cli(distributed.finish)
    except BaseException as e:   # a bug (its traceback), a usage error: the others are told
      if distributed.count() > 1 and not isinstance(e, SystemExit):
        if distributed.from_another_process(e):
          distributed.await_others()     # another process stopped: named, and this one ends
        line = f"{distributed.who()}: {type(e).__name__}: {e}".splitlines()[0]
        if isinstance(e, app.UsageError):
          print(f"error: {line}", file=sys.stderr)
        else:
          traceback.print_exc()
        distributed.fail(line)
      raise
    sys.exit(status)

  app.run(wrapped, flags_parser=parse_flags)


def _command_name() -> str:
  spec = getattr(sys.modules.get("__main__"), "__spec__", None)
  name = getattr(spec, "name", None)
  return f"python -m {name}" if name and name != "__main__" else os.path.basename(sys.argv[0])


def no_arguments(argv: list[str]) -> None:
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
