"""The seed paper's setup (Sec. II.C, III.A): MobileNetV3-Small + ConvLSTM, T = 10, batch 32,
Adam at 1e-4 with plain cross-entropy, 80 epochs, 35 train / 10 val episodes of 130 frames
(4,550 / 1,300 frames vs the paper's 4,540 / 1,310), plus 5 test episodes on top.

  python -m jaxnav.train --config=configs/paper.py --workdir=runs/paper
  python -m jaxnav.evaluate --workdir=runs/paper --split=test
"""

from jaxnav import config as jconfig


def get_config():
  c = jconfig.defaults()
  c.data.num_episodes = 50
  c.data.worlds_per_batch = 25
  c.data.split_fractions = (0.7, 0.2, 0.1)    # 35 / 10 / 5 episodes
  c.model.backbone = "mobilenet_v3_small"
  c.train.seq_len = 10
  c.train.batch_size = 32
  c.train.learning_rate = 1e-4
  c.train.epochs = 80
  c.train.class_balance = "none"              # Algorithm 1: unweighted cross-entropy
  return c
