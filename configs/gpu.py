"""A larger run for one GPU: 1,000 episodes (130k frames), MobileNetV3-Small + ConvLSTM-64,
batch 256 in bfloat16, plain cross-entropy, half the windows mirrored left-right.

  python -m jaxnav.train --config=configs/gpu.py --workdir=runs/gpu
  python -m jaxnav.evaluate --workdir=runs/gpu --split=test

Measured: experiments/results.md, "Current figures" and "GPU training".
"""

from jaxnav import config as jconfig


def get_config():
  c = jconfig.defaults()
  c.data.num_episodes = 1000
  c.data.worlds_per_batch = 500
  c.model.backbone = "mobilenet_v3_small"
  c.model.dtype = "bfloat16"
  c.train.batch_size = 256
  c.train.eval_batch_size = 1024
  c.train.learning_rate = 1e-3
  c.train.epochs = 30
  c.train.class_balance = "none"         # inverse-frequency weights lost on the CPU default
  c.train.mirror_prob = 0.5
  return c
