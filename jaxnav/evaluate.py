"""Evaluate a trained run: `python -m jaxnav.evaluate --workdir=DIR [--split=test] [--which=best]`.

Prints accuracy, macro-F1, per-class precision/recall and the confusion matrix; writes
DIR/eval/<split>.json and PNG figures. The model is rebuilt from DIR alone.
"""

import sys

from absl import app
from absl import flags
from absl import logging

_WORKDIR = flags.DEFINE_string("workdir", None, "A directory written by jaxnav.train.")
_SPLIT = flags.DEFINE_enum("split", "test", ["train", "val", "test"], "Dataset split to evaluate.")
_WHICH = flags.DEFINE_enum("which", "best", ["best", "latest"], "Checkpoint: best val F1 or latest.")
_EXAMPLES = flags.DEFINE_integer("examples", 4, "Example sequences to plot.")
flags.mark_flags_as_required(["workdir"])


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  logging.set_verbosity(logging.WARNING)
  from jaxnav.training import cli, evaluation  # pylint: disable=import-outside-toplevel
  sys.exit(cli.run_cli(lambda: evaluation.evaluate(
      _WORKDIR.value, _SPLIT.value, _WHICH.value, num_examples=_EXAMPLES.value)))


if __name__ == "__main__":
  app.run(main)
