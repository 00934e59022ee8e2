"""Whose labels the model learns: the privileged expert's (the default) or the rule-based
pilot's on every stored frame (`train.teacher = "rules"`: a teacher that sees only the depth
frame, the victim vector and the action flown last), the latter also with the action flown
last as an input (then the labels are a function of the inputs, up to the drone's attitude).

  python -m jaxnav.sweep --config=configs/default.py --sweep=configs/sweeps/teacher.py

Three runs on one shared dataset, each flown over the val scenes after training. Measured
on the CPU default (experiments/results.md, session 14; runs of the same configs, flown over
200 unseen scenes): val windows against each teacher's own labels 0.598 / 0.668 / 0.762
macro-F1; reaching a victim first 50.5% for the expert's student and 71% for the rules'
(two seeds), where the rules themselves reach 75% and the expert 86%. After one DAgger
round (`python -m jaxnav.dagger ... --config.train.teacher=rules`) the rules' student is at
72% and 69.5% (two seeds) and the expert's at 75.5%.
"""


def get_sweep():
  return [
      {"train.teacher": "expert"},
      {"train.teacher": "rules"},
      {"train.teacher": "rules", "model.prev_action_embed_dim": 16},
  ]
