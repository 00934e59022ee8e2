"""Pixel coordinates as input channels (`model.coord_channels`): depth alone, or depth plus
x, y and depth * x, depth * y, from which one convolution can tell whether a pixel lies in
the tube the drone flies through.

  python -m jaxnav.sweep --config=configs/default.py --sweep=configs/sweeps/coords.py

Two runs on one shared dataset. Measured: experiments/training/sweeps/coords/results.md (no
gain, so the option stays off; measured with the action flown last as an input:
`--config.model.prev_action_embed_dim=16` runs it that way).
"""


def get_sweep():
  return {"model.coord_channels": [False, True]}
