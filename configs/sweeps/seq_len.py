"""Sequence length: T = 1, 2, 5, 10 frames per window, one shared dataset.

  python -m jaxnav.sweep --config=configs/default.py --sweep=configs/sweeps/seq_len.py
"""


def get_sweep():
  return {"train.seq_len": [1, 2, 5, 10]}
