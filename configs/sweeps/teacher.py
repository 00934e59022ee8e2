"""Whose labels the model learns: the privileged expert's (the default) or the rule-based
pilot's on every stored frame (`train.teacher = "rules"`: a teacher that sees only the depth
frame, the victim vector and the action flown last), the latter also with the action flown
last as an input (then the labels are a function of the inputs, up to the drone's attitude),
or the rules guarded by the expert (`train.teacher = "guarded"`: the rules' action unless the
expert predicts that it collides). The other teachers' runs learn their labels alone
(`train.cost_weight = 0`: the costs are the expert's scores).

  python -m jaxnav.sweep --config=configs/default.py --sweep=configs/sweeps/teacher.py

Four runs on one shared dataset, each flown over the val scenes after training. Measured:
experiments/results.md, "Teachers: whose labels should the student learn?".
"""


def get_sweep():
  return [
      {"train.teacher": "expert"},
      {"train.teacher": "rules", "train.cost_weight": 0.0},
      {"train.teacher": "rules", "model.prev_action_embed_dim": 16, "train.cost_weight": 0.0},
      {"train.teacher": "guarded", "train.cost_weight": 0.0},
  ]
