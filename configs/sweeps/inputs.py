"""What the model is told besides its frames and the victim vector, judged by flying it:
nothing (the default), the action flown last, the drone's odometry (velocity and angular
velocity in the heading frame), or the victim vector's change between the last two frames.

  python -m jaxnav.sweep --config=configs/default.py --sweep=configs/sweeps/inputs.py

Four runs on one shared dataset; each flies the 36 val scenes in closed loop after training
(the table's fly/* columns). Measured on the CPU default (experiments/results.md, session
7; val and test scenes together, 54 episodes): reaching a victim before any collision in
52% of them with frames alone, 28% given the action flown last, 0 given the odometry,
although the windowed val macro-F1 orders them the other way (0.606, 0.797, 0.740).
Either input lets the model learn to go on with what the drone is doing. So does the victim
vector's change (session 10, 200 unseen scenes): val 0.675 against 0.606, and a victim
reached first in 33% against 55% (43% timeouts: at rest at the start, it waits).
"""


def get_sweep():
  return [
      {"model.prev_action_embed_dim": 0, "model.odometry_embed_dim": 0},
      {"model.prev_action_embed_dim": 16, "model.odometry_embed_dim": 0},
      {"model.prev_action_embed_dim": 0, "model.odometry_embed_dim": 16},
      {"model.prev_action_embed_dim": 0, "model.victim_change": True},
  ]
