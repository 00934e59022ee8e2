"""The CPU default: 60 episodes x 195 steps (twice the paper's 5,850 frames, so the 12
validation scenes hold every action), a small CNN + ConvLSTM-32 on T = 5 frames;
generate + train + evaluate take about 12 minutes on two cores.

  python -m jaxnav.train --config=configs/default.py --workdir=runs/default
  python -m jaxnav.evaluate --workdir=runs/default --split=test
"""

from jaxnav import config as jconfig


def get_config():
  c = jconfig.defaults()
  c.data.num_episodes = 60
  c.model.backbone = "small_cnn"
  c.model.width = 0.5
  c.model.convlstm_features = 32
  c.model.victim_embed_dim = 16
  c.model.head_hidden = 64
  c.train.seq_len = 5
  c.train.batch_size = 32
  c.train.learning_rate = 1e-3
  c.train.epochs = 10
  # Inverse-frequency weights (up to 21x for "up") kept this small model from fitting at all
  # (train accuracy ~0.45 after 12 epochs vs 0.76 with plain CE; experiments/results.md).
  c.train.class_balance = "none"
  return c
