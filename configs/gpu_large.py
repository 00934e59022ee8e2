"""`configs/gpu.py` on eight times the scenes: 8,000 episodes (1.5M frames), 10 epochs, every
split kept on the device (about 15 GiB of uint16 depth: an 80 GB H100 or an H200).

The frames-only model's val macro-F1 grows with the number of training scenes and had not
levelled off at 5,600 (experiments/results.md, session 13; 10 epochs each, one H200):
697 train scenes 0.712 (three seeds), 2,788 0.772, 5,569 0.787, in 6 min 47 s end
to end (generation 94 s, then 191 steps/s at batch 256).

  python -m jaxnav.train --config=configs/gpu_large.py --workdir=runs/gpu_large
  python -m jaxnav.evaluate --workdir=runs/gpu_large --split=test
"""

import pathlib

from jaxnav import config as jconfig


def get_config():
  c = jconfig.load_config_file(pathlib.Path(__file__).with_name("gpu.py"))
  c.data.num_episodes = 8000
  c.train.epochs = 10
  c.train.device_data_max_mb = 30000
  return c
