"""Benchmarks: `python -m jaxnav.benchmark {render,generate,latency,train,expert,fly} [--flags]`.

Each takes `--config=FILE` with `--config.x.y=v` overrides (where it reads a config), prints a
table and writes JSON (and a PNG where useful) to --out. Timings are taken after warm-up with
block_until_ready; compile time is reported apart. `--helpfull` after a command lists its flags.
"""

import importlib
import sys

from jaxnav import cli

COMMANDS = {
    "render": "jaxnav.benchmarks.render",      # depth frames/s vs MuJoCo's C mj_multiRay
    "generate": "jaxnav.benchmarks.generate",  # labelled frames/s, paper-sized dataset wall time
    "latency": "jaxnav.benchmarks.latency",    # per-frame inference latency (streaming vs window)
    "train": "jaxnav.benchmarks.train",        # training sequences/s of the jitted step
    "expert": "jaxnav.benchmarks.expert",      # expert success / collisions / timeouts
    "fly": "jaxnav.benchmarks.fly",            # closed-loop rates over training seeds
}


def main():
  if len(sys.argv) < 2 or sys.argv[1] not in COMMANDS:
    sys.exit(f"usage: python -m jaxnav.benchmark {{{','.join(COMMANDS)}}} [--flags]")
  module = importlib.import_module(COMMANDS[sys.argv[1]])   # defines the command's flags

  def run(argv):
    if len(argv) > 2:
      raise cli.app.UsageError(f"unexpected arguments: {argv[2:]}")
    module.run()

  cli.run(run, processes=sys.argv[1] == "train")   # `train --processes=...` runs as a job


if __name__ == "__main__":
  main()
