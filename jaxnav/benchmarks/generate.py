"""Labelled-frame throughput (physics + birds + render + expert) and the paper-sized dataset's wall time."""

import pathlib
import shutil
import tempfile
import time

import jax
import jax.numpy as jnp
import ml_collections
from absl import flags

from jaxnav import cli
from jaxnav import config as jconfig
from jaxnav.data import episodes, recorder
from jaxnav.data.generate import generate
from jaxnav.render.camera import Camera
from jaxnav.reporting import device_name, print_table, timed, write_results
from jaxnav.sim.env import Env

_CONFIG = cli.define_config("configs/default.py")
_WORLDS = cli.define_numbers("worlds", [45, 180], "Worlds stepped per call.")
_STEPS = flags.DEFINE_integer("steps", 10, "Control steps per timed call.", lower_bound=1)
_PAPER = flags.DEFINE_boolean("paper_dataset", True, "Also time `generate` of the paper-sized "
                              "dataset (30 episodes of the config) end to end.")
_OUT = flags.DEFINE_string("out", "runs/benchmarks", "Output folder.")


def run():
  cfg = cli.config_value(_CONFIG)
  steps = _STEPS.value
  env = Env(cfg)
  rows = []
  chunk = recorder.make_chunk_fn(env, Camera(env), steps)
  init = jax.jit(lambda e: episodes.init_batch(env, cfg.seed, e))
  for worlds in _WORLDS.value:
    init(jnp.arange(worlds))                                 # compile
    t = time.perf_counter()                                  # scenes, reset, the expert's map
    models, states, keys = jax.block_until_ready(init(jnp.arange(worlds)))
    init_s = time.perf_counter() - t
    compile_s, best = timed(lambda: chunk(models, states, (), keys)[3]["label"])
    rows.append(dict(worlds=worlds, steps=steps, objects=env.layout.num_objects,
                     resolution=f"{cfg.camera.width}x{cfg.camera.height}",
                     labelled_fps=round(worlds * steps / best), compile_s=round(compile_s, 1),
                     init_s=round(init_s, 2)))
  extra = {}
  if _PAPER.value:
    paper = ml_collections.ConfigDict(cfg.to_dict())
    paper.data.num_episodes = jconfig.defaults().data.num_episodes     # 5,850 frames
    paper.data.worlds_per_batch = min(paper.data.worlds_per_batch, paper.data.num_episodes)
    tmp = pathlib.Path(tempfile.mkdtemp()) / "dataset"
    t = time.perf_counter()
    man = generate(paper, tmp, progress=True)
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
  print("results:", write_results(_OUT.value, "generate", rows, extra))
