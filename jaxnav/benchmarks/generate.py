"""Labelled-frame throughput (physics + birds + render + expert) and the paper-sized dataset's wall time."""

import pathlib
import shutil
import tempfile
import time

import jax
import jax.numpy as jnp

from jaxnav import config as jconfig
from jaxnav.benchmarks import device_name, overrides, print_table, timed, write_results
from jaxnav.data import rollout
from jaxnav.sim.env import Env
from jaxnav.training.sweep import apply_overrides


def add_arguments(p):
  p.add_argument("--worlds", type=int, nargs="+", default=[45, 180])
  p.add_argument("--steps", type=int, default=10, help="control steps per timed call")
  p.add_argument("--paper-dataset", action="store_true", default=True,
                 help="also time `generate` of the default (paper-sized) dataset end to end")
  p.add_argument("--no-paper-dataset", dest="paper_dataset", action="store_false")
  p.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                 help="config overrides, e.g. expert.route_cell_m=0.5")
  p.add_argument("--out", default="runs/benchmarks")


def run(args):
  cfg = jconfig.validate(apply_overrides(jconfig.defaults(), overrides(args.set)))
  env = Env(cfg)
  rows = []
  chunk = rollout.make_chunk_fn(env, args.steps)
  init = jax.jit(lambda e: rollout.init_batch(env, cfg.seed, e))
  for worlds in args.worlds:
    init(jnp.arange(worlds))                                 # compile
    t = time.perf_counter()                                  # scenes, reset, the expert's map
    models, states, keys = jax.block_until_ready(init(jnp.arange(worlds)))
    init_s = time.perf_counter() - t
    compile_s, best = timed(lambda: chunk(models, states, (), keys)[3]["label"])
    rows.append(dict(worlds=worlds, steps=args.steps, objects=env.layout.num_objects,
                     resolution=f"{cfg.camera.width}x{cfg.camera.height}",
                     labelled_fps=round(worlds * args.steps / best), compile_s=round(compile_s, 1),
                     init_s=round(init_s, 2)))
  extra = {}
  if args.paper_dataset:
    from jaxnav.data.generate import generate
    tmp = pathlib.Path(tempfile.mkdtemp()) / "dataset"
    t = time.perf_counter()
    man = generate(cfg, tmp, progress=True)
    seconds = time.perf_counter() - t
    shutil.rmtree(tmp.parent)
    extra = dict(paper_dataset=dict(frames=man["num_frames"], seconds=round(seconds, 1),
                                    expert_success_rate=man["expert"]["success_rate"],
                                    expert_collision_rate=man["expert"]["collision_rate"],
                                    label_counts=man["label_counts"]))
  print(f"device: {device_name()}")
  print_table(rows)
  if extra:
    p = extra["paper_dataset"]
    print(f"paper-sized dataset: {p['frames']} frames in {p['seconds']} s (compile included); "
          f"expert success {100 * p['expert_success_rate']:.1f}%, collisions "
          f"{100 * p['expert_collision_rate']:.1f}%")
  print("results:", write_results(args.out, "generate", rows, extra))
