"""Evaluate a trained run: `python -m jaxnav.evaluate --workdir=DIR [--split=test] [--which=best]`.

Prints accuracy, macro-F1, per-class precision/recall and the confusion matrix; writes
DIR/eval/<split>.json and PNG figures. The model is rebuilt from DIR alone.
"""

from absl import flags

from jaxnav import cli

_WORKDIR = flags.DEFINE_string("workdir", None, "A directory written by jaxnav.train.",
                               required=True)
_SPLIT = flags.DEFINE_enum("split", "test", ["train", "val", "test"], "Dataset split to evaluate.")
_WHICH = flags.DEFINE_enum("which", "best", ["best", "latest"], "Checkpoint: best val F1 or latest.")
_EXAMPLES = flags.DEFINE_integer("examples", 4, "Example sequences to plot.", lower_bound=0)


def main(argv):
  cli.no_arguments(argv)
  from jaxnav.evaluation import evaluate  # pylint: disable=import-outside-toplevel
  evaluate.evaluate(_WORKDIR.value, _SPLIT.value, _WHICH.value, num_examples=_EXAMPLES.value)


if __name__ == "__main__":
  cli.run(main)
