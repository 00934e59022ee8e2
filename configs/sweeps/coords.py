"""Pixel coordinates as input channels (`model.coord_channels`): depth alone, or depth plus
x, y and depth * x, depth * y, from which one convolution can tell whether a pixel lies in
the tube the drone flies through.

  python -m jaxnav.sweep --config=configs/default.py --sweep=configs/sweeps/coords.py

Two runs on one shared dataset. Measured on the CPU default (experiments/sweeps/coords.md):
no gain (val macro-F1 0.798 without, 0.792 with), so the option stays off. Measured with the
action flown last as a model input, the default then: add
`--config.model.prev_action_embed_dim=16` to run it that way.
"""


def get_sweep():
  return {"model.coord_channels": [False, True]}
