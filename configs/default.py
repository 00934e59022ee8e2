"""The CPU default, the README's main job: 180 episodes x 195 steps (six times the paper's 5,850
frames), a small CNN + ConvLSTM-32 on T = 2 frames, 6 epochs, then one DAgger round of 2
epochs, in about 15 minutes on two cores from a fresh clone, install included.

  python -m jaxnav.dagger --config=configs/default.py --workdir=runs/default
  python -m jaxnav.evaluate --workdir=runs/default/dagger/last --split=test

Its shape and what it measures: experiments/results.md, "Current figures" and "Closed loop:
does the learned pilot fly?". Two frames still let the ConvLSTM see motion (birds), and the
time saved on longer windows buys scenes ("Training: what lifts the windowed score"). The
drone carries a ring of four 16x16 range cameras besides its camera (forward, left, back,
right), whose clearance the rules read in those four headings and the model in sixteen,
with its change since the frame before; the model sees no other input than the frames, the
victim vector and that clearance: an input that tells it what the drone is doing scores
higher on windows and flies worse ("Inputs: what the model is told about its own motion"). Its loss adds the expected cost of its actions under the expert's
scores, which prices a step into what the ring shows ("Closed loop", the expected cost under
the expert's scores). Its flights also fly the model over the rules, which keeps the rules'
action unless the model prefers another by more than 2 nats, and keep the model, alone and
over the rules, from moving toward scenery the ring shows near, as the rules keep themselves.
"""

from jaxnav import config as jconfig


def get_config():
  c = jconfig.defaults()
  c.data.num_episodes = 180
  c.data.worlds_per_batch = 60
  # Four 16x16 range views of 90 degrees: the rules with them halve their scenery collisions
  # (results.md, "Closed loop", a ring of range cameras), and at 16 px they see a bird three
  # metres out where 8 px misses four in ten; with the parameters' average (below) the model
  # flies higher over the rules than at 8 px ("Closed loop", the parameters' average and a
  # ring of 16 pixels).
  c.camera.ring_pixels = 16
  # 32 capsules for the camera too (the ring keeps its own 32, camera.ring_candidates): at 24
  # the camera dropped one in 0.06% of the frames its DAgger round records, the states the
  # model flies into; at 32 none of the dataset, the round and the flights drops any
  # (results.md, "Closed loop", the ring's own candidate budget).
  c.camera.candidates = (20, 32, 32, 24)
  # The clearance in sixteen headings, and its change since the frame before: the model alone
  # flies 7.7 +- 4.1 points higher over the tune scenes (fewer hovers to the time limit), over
  # the rules as high ("Closed loop", the clearance's change in sixteen headings).
  c.camera.ring_directions = 16
  c.model.clearance_change = True
  c.model.backbone = "small_cnn"
  c.model.width = 0.5
  c.model.convlstm_features = 32
  c.model.victim_embed_dim = 16
  c.model.head_hidden = 64
  c.train.seq_len = 2
  c.train.batch_size = 32
  c.train.learning_rate = 1e-3
  c.train.epochs = 6
  # Every score, the best checkpoint and every flight read the moving average of the
  # parameters (about the last 1,000 steps), not the last step's: the model alone varies
  # less from seed to seed ("Closed loop", the parameters' average and a ring of 16 pixels).
  c.train.average_decay = 0.999
  # Half the log prior added to the logits in the loss lifts the rare classes without
  # reweighting any sample; inverse-frequency weights kept this small model from fitting
  # (results.md, "Training: what lifts the windowed score", loss, sequence length and birds).
  c.train.class_balance = "logit_adjust"
  c.train.logit_adjust_tau = 0.5
  # The expected cost under the expert's scores, weighted 0.5 (of 0.1 and 0.5): alone the
  # model crashes into the scenery a quarter as often as without it, and over the rules it
  # flies best over the tune scenes ("Closed loop", the expected cost).
  c.train.cost_weight = 0.5
  c.dagger.rounds = 1
  c.dagger.fly_split = "test"            # the main job reports the test scenes; no round is
                                         # chosen on them (each round trains on the last)
  # Every flight also flies the model over the rule-based pilot ("model+rules"): 2 nats on the
  # rules' action, the best of 1-4 over the tune scenes (results.md, "Closed loop", the
  # expected cost; without the ring and the cost 4, of 1-10: "the model over the rules").
  c.dagger.rules_prior = 2.0
  # ... and with the rules' own veto: no level move toward scenery the ring shows nearer than
  # expert.backoff_m. Over the tune scenes it never flew worse (+0.5 +- 0.3 points over the
  # rules, scenery collisions 7.0% -> 5.8%: "Closed loop", the rules' veto on the default's
  # flights).
  c.dagger.veto = True
  return c
