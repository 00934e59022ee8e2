"""The `data` config section and the top-level `seed`: what is stored, and what a dataset depends on."""

import os

from jaxnav.expert.config import EXPERT
from jaxnav.render.config import CAMERA, SENSOR
from jaxnav.scene.config import SCENE
from jaxnav.schema import Bool, Field, Fractions, Int, Section
from jaxnav.sim.config import SIM

ROOT = Section("", "the seed every episode's scene, birds and action noise come from", (
    Field("seed", 0, "episode i of a seed is the same world whatever else is generated", Int(0)),
))


def physical_memory_bytes() -> int:
  """This machine's memory (0 where the OS does not say)."""
  try:
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
  except (ValueError, OSError, AttributeError):
    return 0


def generation_bytes(cfg) -> int:
  """A batch's memory while it is recorded, beyond what JAX and the scene take: 16 bytes per
  pixel of each world's every step (the float32 frames of a chunk, their host copy, the uint16
  frames kept for the episode, flattened and written) and 64 per pixel of each world (the
  renderer's buffers). Measured: peak RSS grows by 15.4 bytes per world-step-pixel from
  64x64 to 1024x1024 frames (3 worlds x 24 steps; experiments/results.md, "Data engine")."""
  pixels = cfg.camera.width * cfg.camera.height
  worlds = cfg.data.worlds_per_batch
  return worlds * cfg.data.steps_per_episode * pixels * 16 + worlds * pixels * 64


def _check_lengths(cfg) -> list[str]:
  d, errors = cfg.data, []
  if not 1 <= d.min_episode_frames <= d.steps_per_episode:
    errors.append(f"data.min_episode_frames = {d.min_episode_frames!r}: must be an integer in "
                  f"[1, data.steps_per_episode] ([1, {d.steps_per_episode}])")
  need, have = generation_bytes(cfg), physical_memory_bytes()
  if have and need > have:
    errors.append(f"recording a batch of {d.worlds_per_batch} worlds x {d.steps_per_episode} "
                  f"steps of {cfg.camera.width}x{cfg.camera.height} depth needs about "
                  f"{need / 2**30:.1f} GiB, more than this machine's {have / 2**30:.1f} GiB: "
                  "lower camera.width / camera.height or data.worlds_per_batch")
  return errors


DATA = Section("data", "what is stored: episodes recorded as verified shards, split by episode", (
    Field("num_episodes", 30, "30 x 195 = 5,850 frames, the paper's dataset size", Int(1, 1 << 28)),
    Field("steps_per_episode", 195, "control steps (frames) per episode: 19.5 s of flight", Int(1)),
    Field("worlds_per_batch", 30, "worlds stepped in parallel (one shard per batch and split)", Int(1)),
    Field("split_fractions", (0.7, 0.2, 0.1), "of the episodes, in id order",
          Fractions(("train", "val", "test"))),
    Field("min_episode_frames", 10, "shorter episodes (an early crash) are dropped", Int(1)),
    Field("sensor_noise", False, "store depth as the `sensor` section's camera would report it, "
          "and the clearance of a ring whose views report the same way (the ideal depth "
          "otherwise)", Bool()),
), checks=(_check_lengths,))

# What a dataset depends on: its config.json holds these, and a rerun must match them.
SECTIONS = (ROOT, SCENE, SIM, CAMERA, SENSOR, EXPERT, DATA)
NAMES = ("seed", "scene", "sim", "camera", "expert", "data")


def names(cfg) -> tuple[str, ...]:
  """The config entries a dataset of cfg depends on (the sensor's only if it records noisy
  depth, so training with the sensor as augmentation reuses an ideal dataset)."""
  return NAMES + (("sensor",) if cfg.data.sensor_noise else ())
