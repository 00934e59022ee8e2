"""How the head reads the ConvLSTM's last hidden state (`model.readout`): the mean over the map
(the paper's), its row and column profiles, or every cell.

  python -m jaxnav.sweep --config=configs/default.py --sweep=configs/sweeps/readout.py

Three runs on one shared dataset, each flown over the val scenes. Measured with a DAgger
round over the tune scenes: experiments/results.md, "Closed loop", where the head can see a
feature.
"""


def get_sweep():
  return {"model.readout": ["mean", "profiles", "flatten"]}
