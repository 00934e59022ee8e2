"""Ablation: CNN-only (T=1) vs CNN+ConvLSTM (T=10), on scenes without and with birds.

  python -m jaxnav.sweep --config=configs/default.py --sweep=configs/sweeps/ablation.py

Four runs; the two bird settings are two datasets (each shared by its two runs).
"""

from jaxnav import config as jconfig


def get_sweep():
  return {"scene.num_birds": [0, jconfig.defaults().scene.num_birds],
          "train.seq_len": [1, 10]}
