"""The seed paper's setup (Sec. II.C, III.A): MobileNetV3-Small + ConvLSTM, T = 10, batch 32,
Adam at 1e-4 with plain cross-entropy, 80 epochs, as many train / val episodes (of the default
length) as come closest to the paper's 4,540 / 1,310 frames, plus ~10% test episodes on top.

  python -m jaxnav.train --config=configs/paper.py --workdir=runs/paper
  python -m jaxnav.evaluate --workdir=runs/paper --split=test
"""

from jaxnav import config as jconfig

PAPER_TRAIN_FRAMES, PAPER_VAL_FRAMES = 4540, 1310


def get_config():
  c = jconfig.defaults()
  steps = c.data.steps_per_episode            # 195: 23 / 7 / 3 episodes, 4,485 / 1,365 frames
  n_train, n_val = round(PAPER_TRAIN_FRAMES / steps), round(PAPER_VAL_FRAMES / steps)
  n_test = max(1, round(0.1 * (n_train + n_val)))
  n = n_train + n_val + n_test
  c.data.num_episodes = n
  c.data.worlds_per_batch = min(n, 48)
  c.data.split_fractions = (n_train / n, n_val / n, n_test / n)
  c.model.backbone = "mobilenet_v3_small"
  c.train.seq_len = 10
  c.train.batch_size = 32
  c.train.learning_rate = 1e-4
  c.train.epochs = 80
  c.train.class_balance = "none"              # Algorithm 1: unweighted cross-entropy
  return c
