"""Label noise: 0, 20, 40, 60 % random wrong actions, and 40, 70, 85 % 'target_motion' labels
(the action toward the victim, ignoring obstacles: the labelling failure the paper suspects).

  python -m jaxnav.sweep --config=configs/default.py --sweep=configs/sweeps/label_noise.py

Noise touches training labels only; validation is always scored on the expert's labels. The
runs learn the labels alone (`train.cost_weight = 0`: the expert's scores are not corrupted).
"""


def get_sweep():
  runs = [{"train.label_noise": p, "train.label_noise_mode": "random", "train.cost_weight": 0.0}
          for p in (0.0, 0.2, 0.4, 0.6)]
  runs += [{"train.label_noise": p, "train.label_noise_mode": "target_motion",
            "train.cost_weight": 0.0} for p in (0.4, 0.7, 0.85)]
  return runs
