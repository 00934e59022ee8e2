"""Sequence length: T = 1, 2, 5, 10 frames per window, one shared dataset.

  python -m jaxnav.sweep --config=configs/default.py --sweep=configs/sweeps/seq_len.py
"""


def get_sweep():
  # One frame has no clearance change to read (configs/default.py reads it from T = 2).
  return ([{"train.seq_len": 1, "model.clearance_change": False}]
          + [{"train.seq_len": t} for t in (2, 5, 10)])
