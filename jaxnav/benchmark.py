"""Benchmarks: `python -m jaxnav.benchmark {render,generate,latency,train,expert} [options]`.

Each prints a table and writes JSON (and a PNG where useful) to --out. Timings are
taken after warm-up with block_until_ready; compile time is reported apart.
"""

import argparse
import importlib
import sys

COMMANDS = {
    "render": "jaxnav.benchmarks.render",      # depth frames/s vs MuJoCo's C mj_multiRay
    "generate": "jaxnav.benchmarks.generate",  # labelled frames/s, paper-sized dataset wall time
    "latency": "jaxnav.benchmarks.latency",    # per-frame inference latency (streaming vs window)
    "train": "jaxnav.benchmarks.train",        # training sequences/s of the jitted step
    "expert": "jaxnav.benchmarks.expert",      # expert success / collisions / timeouts
}


def main(argv=None):
  argv = sys.argv[1:] if argv is None else argv
  if not argv or argv[0] not in COMMANDS:
    sys.exit(f"usage: python -m jaxnav.benchmark {{{','.join(COMMANDS)}}} [--help]")
  module = importlib.import_module(COMMANDS[argv[0]])
  parser = argparse.ArgumentParser(prog=f"python -m jaxnav.benchmark {argv[0]}",
                                   description=module.__doc__)
  module.add_arguments(parser)
  module.run(parser.parse_args(argv[1:]))


if __name__ == "__main__":
  main()
