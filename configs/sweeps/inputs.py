"""What the model is told besides its frames and the victim vector, judged by flying it:
nothing (the default), the action flown last, the drone's odometry (velocity and angular
velocity in the heading frame), or the victim vector's change between the last two frames.

  python -m jaxnav.sweep --config=configs/default.py --sweep=configs/sweeps/inputs.py

Four runs on one shared dataset; each flies the val scenes in closed loop after training
(the table's fly/* columns). Measured: experiments/results.md, "Inputs: what the model is
told about its own motion" and "Closed loop" (first flights): each such input scores higher
on windows and flies worse.
"""


def get_sweep():
  return [
      {"model.prev_action_embed_dim": 0, "model.odometry_embed_dim": 0},
      {"model.prev_action_embed_dim": 16, "model.odometry_embed_dim": 0},
      {"model.prev_action_embed_dim": 0, "model.odometry_embed_dim": 16},
      {"model.prev_action_embed_dim": 0, "model.victim_change": True},
  ]
