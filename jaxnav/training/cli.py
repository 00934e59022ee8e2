"""What the command-line entry points share: user-fixable errors as one clear line, no traceback."""

from __future__ import annotations

import sys

from jaxnav.config import ConfigError
from jaxnav.data.shards import DataError


def user_errors() -> tuple[type[BaseException], ...]:
  from jaxnav.training.checkpoint import CheckpointError  # pylint: disable=import-outside-toplevel
  from jaxnav.training.loop import TrainingDiverged  # pylint: disable=import-outside-toplevel
  return (ConfigError, DataError, CheckpointError, TrainingDiverged)


def parse_flags(argv: list[str]) -> list[str]:
  """absl's flag parsing with an unknown `--config.x.y` override reported in one line, not a
  traceback (config_flags raises KeyError/AttributeError for those)."""
  from absl import flags  # pylint: disable=import-outside-toplevel
  try:
    return flags.FLAGS(argv)
  except flags.Error as e:
    print(f"error: {e}\nPass --helpshort or --helpfull to see help on flags.", file=sys.stderr)
  except (KeyError, AttributeError) as e:
    print(f"error: {unknown_override(argv, e)}", file=sys.stderr)
  sys.exit(1)


def unknown_override(argv: list[str], error: BaseException) -> str:
  """One line naming the `--config.x.y=v` override(s) whose field the config lacks, with the
  nearest known field (config_flags raises a KeyError whose text is an escaped repr)."""
  import difflib  # pylint: disable=import-outside-toplevel
  from jaxnav import config as jconfig  # pylint: disable=import-outside-toplevel
  known = list(jconfig.flat_fields(jconfig.defaults()))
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
  return "an override names no config field: " + text.encode().decode("unicode_escape").replace("\n", " ")


def run_cli(fn) -> int:
  """Runs fn(); a user-fixable error is printed as 'error: ...' with exit status 1."""
  try:
    fn()
  except user_errors() as e:
    print(f"error: {e}", file=sys.stderr)
    return 1
  return 0


def train_main(cfg, workdir) -> dict:
  from jaxnav.training import loop, validate_all  # pylint: disable=import-outside-toplevel
  validate_all(cfg)
  result = loop.train(cfg, workdir)
  best = result.get("best") or {}
  print(f"done: {result['epoch']} epochs, {result['step']} steps; best val/macro_f1 "
        f"{best.get('val/macro_f1', float('nan')):.4f} at epoch {best.get('epoch', '-')}; "
        f"checkpoints in {workdir}/checkpoints")
  return result


def config_command(run, workdir_help: str) -> None:
  """The entry point of a `--config=configs/<name>.py --workdir=DIR` command (`jaxnav.train`,
  `jaxnav.dagger`): parses the flags (`--config.x.y=v` overrides, unknown fields in one
  line), then exits with `run_cli(lambda: run(cfg, workdir))`'s status."""
  from absl import app, flags, logging  # pylint: disable=import-outside-toplevel
  from ml_collections import config_flags  # pylint: disable=import-outside-toplevel
  config = config_flags.DEFINE_config_file("config", None, "Config file (configs/<name>.py).",
                                           lock_config=True)
  workdir = flags.DEFINE_string("workdir", None, workdir_help)
  flags.mark_flags_as_required(["config", "workdir"])

  def main(argv):
    if len(argv) > 1:
      raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    logging.set_verbosity(logging.WARNING)   # Orbax logs every file it writes at INFO
    sys.exit(run_cli(lambda: run(config.value, workdir.value)))

  app.run(main, flags_parser=parse_flags)
