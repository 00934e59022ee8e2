"""Weighting the first frame of a manoeuvre (`train.change_weight`): windows whose label
differs from the action flown last are a seventh of the windows and two thirds of the
model's errors.

  python -m jaxnav.sweep --config=configs/default.py --sweep=configs/sweeps/onsets.py

Two runs on one shared dataset. Measured: experiments/results.md, "Inputs: what the model is
told about its own motion" (the victim vector's change, and onset weighting) and "Training"
(changes tried on the CPU default).
"""


def get_sweep():
  return {"train.change_weight": [1.0, 3.0]}
