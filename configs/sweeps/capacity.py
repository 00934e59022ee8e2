"""The CPU default's small CNN at twice the width, ConvLSTM and head (`model.width`,
`model.convlstm_features`, `model.head_hidden`): is the default short of capacity?

  python -m jaxnav.sweep --config=configs/default.py --sweep=configs/sweeps/capacity.py

Two runs on one shared dataset. Its training accuracy (0.80 under prev-action dropout)
stays below its val accuracy (0.85), the sign of a model that underfits.
"""


def get_sweep():
  return [{"model.width": 0.5, "model.convlstm_features": 32, "model.head_hidden": 64},
          {"model.width": 1.0, "model.convlstm_features": 64, "model.head_hidden": 128}]
