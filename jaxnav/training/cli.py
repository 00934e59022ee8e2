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
    msg = str(e.args[0] if e.args else e).strip("'\"")
    bad = [a for a in argv[1:] if a.startswith("--config.")]
    print(f"error: unknown config field in the overrides {bad}: {msg}", file=sys.stderr)
  sys.exit(1)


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
