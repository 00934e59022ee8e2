"""Weighting the first frame of a manoeuvre (`train.change_weight`): windows whose label
differs from the action flown last are a seventh of the windows and two thirds of the
model's errors (experiments/results.md, sessions 3-4).

  python -m jaxnav.sweep --config=configs/default.py --sweep=configs/sweeps/onsets.py

Two runs on one shared dataset. Measured on the CPU default (session 4): val macro-F1 0.798
at weight 1 and 0.788 at weight 3, with a noisier curve; the onsets are not a matter of
how much the loss cares about them. Measured with the action flown last as a model input,
the default then: add `--config.model.prev_action_embed_dim=16` to run it that way.

Judged in closed loop (session 10, frames-only default, 200 unseen scenes): weight 3 lowers
val macro-F1 (0.558 against 0.606) and raises the share of scenes where a victim is reached
first (62.5% and 68% over two training seeds, against 55% and 57%); with `model.victim_change=True` as well 0.615 and 63% (the
change alone: 33%): weighting the onsets undoes the copying that an input telling what the
drone is doing invites. After one DAgger round: 77.5% and 58.5% (two seeds) without the
change, 68% with it, against the default's 73.5%, and the weighted model scores 0.549 on
val windows (experiments/results.md, session 10).
"""


def get_sweep():
  return {"train.change_weight": [1.0, 3.0]}
