"""`configs/gpu.py` on eight times the scenes: 8,000 episodes (1.5M frames), 10 epochs, every
split kept on the device (about 15 GiB of uint16 depth: an 80 GB H100 or an H200).

  python -m jaxnav.train --config=configs/gpu_large.py --workdir=runs/gpu_large
  python -m jaxnav.evaluate --workdir=runs/gpu_large --split=test

The windowed score grows with the training scenes (experiments/results.md, "Training: what
lifts the windowed score", more scenes, higher macro-F1).
"""

import pathlib

from jaxnav import config as jconfig


def get_config():
  c = jconfig.load_config_file(pathlib.Path(__file__).with_name("gpu.py"))
  c.data.num_episodes = 8000
  c.train.epochs = 10
  c.train.device_data_max_mb = 30000
  return c
