"""The CPU default: 180 episodes x 195 steps (six times the paper's 5,850 frames), a small
CNN + ConvLSTM-32 on T = 2 frames, 6 epochs; install + generate + train + evaluate take
6 minutes on two cores from a fresh clone (340 s; 10-11 minutes with other jobs running).

Why this shape (experiments/results.md, session 3): with the action flown last as an
input, longer windows did not score higher at equal epochs (ablation: T = 1 and T = 10
within 0.004 of each other), while every frame of a window costs CPU time. Two frames
still let the ConvLSTM see motion (birds), and the time saved buys three times the
scenes, which the rare classes (hover: ~1% of frames) need most.

  python -m jaxnav.train --config=configs/default.py --workdir=runs/default
  python -m jaxnav.evaluate --workdir=runs/default --split=test
"""

from jaxnav import config as jconfig


def get_config():
  c = jconfig.defaults()
  c.data.num_episodes = 180
  c.data.worlds_per_batch = 60
  c.model.backbone = "small_cnn"
  c.model.width = 0.5
  c.model.convlstm_features = 32
  c.model.victim_embed_dim = 16
  c.model.head_hidden = 64
  c.train.seq_len = 2
  c.train.batch_size = 32
  c.train.learning_rate = 1e-3
  c.train.epochs = 6
  # Inverse-frequency weights (up to 21x for "up") kept this small model from fitting at all
  # (train accuracy ~0.45 after 12 epochs vs 0.76 with plain CE). Half the log prior added to
  # the logits in the loss lifts the rare classes without reweighting any sample: val
  # macro-F1 0.767 vs 0.760 plain, test 0.758 vs 0.732, hover F1 0.18 -> 0.41
  # (experiments/results.md, session 3; the full prior, tau = 1, costs the others more).
  c.train.class_balance = "logit_adjust"
  c.train.logit_adjust_tau = 0.5
  return c
