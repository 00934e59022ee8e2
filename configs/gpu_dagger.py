"""The GPU recipe of the closed-loop target: `configs/gpu.py` (1,000 scenes, MobileNetV3-Small +
ConvLSTM-64, bf16) with the CPU default's ring of range cameras (its clearance in sixteen
headings and that clearance's change since the frame before) and expected-cost loss,
trained 10 epochs, then three DAgger rounds of 500 fresh scenes each (3 epochs of 600 steps
a round, over the dataset and every recording so far). Every round flies the 200 val scenes
alone and over the rules (2 nats, the CPU default's weight); the round whose model flew best
there over the rules is the one reported. Three seeds on one H100, in two device calls,
each seed's round chosen by its val flights alone, flew 79.7 +- 0.1% of 1,000 unseen scenes
over the rules, the rules 76.2%, the expert 85.1%; five rounds, chosen over the rules, flew
79.8 +- 0.1%, their val curve flat after the third (experiments/results.md, "Closed loop",
the GPU recipe in full, and five rounds of it).

  python -m jaxnav.dagger --config=configs/gpu_dagger.py --workdir=runs/gpu_dagger
  python -m jaxnav.benchmark fly --workdir=runs/gpu_dagger/dagger/best --split=unseen --episodes=1000

Three seeds on one GPU, resumable across device calls of 10 minutes (the run's state without
its frames comes back as a tar in parts, experiments/closed_loop/carry_state.py, and is
carried into the next call):

  bash experiments/gpu_bench.sh gpu_dagger
"""

import pathlib

from jaxnav import config as jconfig


def get_config():
  c = jconfig.load_config_file(pathlib.Path(__file__).with_name("gpu.py"))
  c.train.epochs = 10
  c.dagger.rounds = 3                  # flat over the rules on val after the third
  c.dagger.scenes = "fresh"
  c.dagger.episodes = 500
  c.dagger.epochs = 3
  c.dagger.steps_per_epoch = 600       # a round costs the same however many frames are recorded
  c.dagger.fly_split = "val"           # the best round is chosen on val, never on unseen
  c.dagger.rules_prior = 2.0
  c.dagger.choose_by = "over_rules"    # the pilot reported first
  # The ring in sixteen headings and its change, the cost and the prior: configs/default.py.
  # Its 16 px ring with the parameters' average flew no higher here over the rules on val
  # (results.md, "Closed loop", the GPU recipe with the 16 px ring and the parameters' average).
  c.camera.ring_pixels = 8
  c.camera.ring_directions = 16
  c.model.clearance_change = True
  c.train.cost_weight = 0.5
  return c
