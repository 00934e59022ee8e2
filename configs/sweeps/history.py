"""What the model is told about the past: the action flown last (`model.prev_action_embed_dim`,
hidden on `train.prev_action_dropout` of the training windows) and how many frames it sees
(`train.seq_len`).

  python -m jaxnav.sweep --config=configs/default.py --sweep=configs/sweeps/history.py
  python -m jaxnav.evaluate --workdir=DIR/runs/<run> --split=val   # for each run

Seven runs on one shared dataset. The windowed scores give the model the action the expert's
drone flew; `evaluate` also streams every episode with the model's own previous prediction
fed back instead ("fed its own predictions"), which is what a policy flying on its own has.
The CPU default (16, 0.25, T = 2) scores 0.846 / 0.797 windowed and 0.620 / 0.440 fed back:
it copies its input.
"""


def get_sweep():
  return [
      {"model.prev_action_embed_dim": 16, "train.prev_action_dropout": 0.25, "train.seq_len": 2},
      {"model.prev_action_embed_dim": 16, "train.prev_action_dropout": 0.5, "train.seq_len": 2},
      {"model.prev_action_embed_dim": 16, "train.prev_action_dropout": 0.75, "train.seq_len": 2},
      {"model.prev_action_embed_dim": 16, "train.prev_action_dropout": 0.5, "train.seq_len": 5},
      {"model.prev_action_embed_dim": 0, "train.prev_action_dropout": 0.25, "train.seq_len": 2},
      {"model.prev_action_embed_dim": 0, "train.prev_action_dropout": 0.25, "train.seq_len": 5},
      {"model.prev_action_embed_dim": 0, "train.prev_action_dropout": 0.25, "train.seq_len": 10},
  ]
