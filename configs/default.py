"""The CPU default: 180 episodes x 195 steps (six times the paper's 5,850 frames), a small
CNN + ConvLSTM-32 on T = 2 frames, 6 epochs, then one DAgger round of 2 epochs; the
README's first command (install, generate, train, DAgger, flights, evaluate) takes about
11-12 minutes on two cores from a fresh clone.

Why this shape (experiments/results.md): longer windows did not score higher at equal
epochs (session 3: T = 1 and T = 10 within 0.004 of each other; session 7, without the
action input: T = 2 / 5 / 10 at 0.60 / 0.61 / 0.59 on the H100), nor fly better (T = 1 and
T = 2 both reach a victim in 52% of 54 held-out episodes), while every frame of a window
costs CPU time. Two frames still let the ConvLSTM see motion (birds), and the time saved
buys three times the scenes, which the rare classes (hover: ~1% of frames) need most.

The model sees frames and the victim vector only (`model.prev_action_embed_dim = 0`, the
default since session 7). Given the action flown last it scores 0.797 on val windows
against 0.60 without, and reaches a victim in closed loop in 30.5% of 200 new scenes
against 55% (`python -m jaxnav.fly`): it learns to go on with what it flew.

One DAgger round follows (`python -m jaxnav.dagger`, session 8): the trained model flies
the 126 train scenes, the expert labels every state it reached, and two more epochs run on
the dataset plus that recording. Over 200 new scenes it lifts the rate of reaching a victim
before any collision from 55% to 73.5% (the expert: 86%); rounds 2 and 3 reached 77.5%
and 64%, for 11 more CPU minutes (experiments/results.md, session 8; on the session-11
dataset, where no bird starts near the drone: 50.5% -> 75.5%, the rules 75%). With the
action input as well, DAgger lifts 30.5% to 66.5%: the default still leaves that input
out. Both models fly the test scenes for the rounds table.

  python -m jaxnav.dagger --config=configs/default.py --workdir=runs/default
  python -m jaxnav.evaluate --workdir=runs/default/dagger/last --split=test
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
  c.dagger.rounds = 1
  c.dagger.fly_split = "test"            # the README's main job reports the test scenes; no
                                         # round is chosen on them (each round trains on the last)
  return c
