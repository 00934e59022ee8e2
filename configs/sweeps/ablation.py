"""Ablation: CNN-only (T=1) vs CNN+ConvLSTM (T=10), on scenes without and with birds.

  python -m jaxnav.sweep --config=configs/default.py --sweep=configs/sweeps/ablation.py

Four runs; the two bird settings are two datasets (each shared by its two runs).
"""

from jaxnav import config as jconfig


def get_sweep():
  # One frame has no clearance change to read (configs/default.py reads it from T = 2).
  return [{"scene.num_birds": birds, **frames}
          for birds in (0, jconfig.defaults().scene.num_birds)
          for frames in ({"train.seq_len": 1, "model.clearance_change": False},
                         {"train.seq_len": 10})]
