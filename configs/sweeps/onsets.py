"""Weighting the first frame of a manoeuvre (`train.change_weight`): windows whose label
differs from the action flown last are a seventh of the windows and two thirds of the
model's errors (experiments/results.md, sessions 3-4).

  python -m jaxnav.sweep --config=configs/default.py --sweep=configs/sweeps/onsets.py

Two runs on one shared dataset. Measured on the CPU default (session 4): val macro-F1 0.798
at weight 1 and 0.788 at weight 3, with a noisier curve; the onsets are not a matter of
how much the loss cares about them. Measured with the action flown last as a model input,
the default then: add `--config.model.prev_action_embed_dim=16` to run it that way.
"""


def get_sweep():
  return {"train.change_weight": [1.0, 3.0]}
