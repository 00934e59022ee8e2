"""What the expert's hysteresis remembers (`expert.memory`) after an executed-action
perturbation: the action flown ("flown", the default: the model's input) or its own last
choice ("plan": the perturbation is a disturbance it does not carry on with).

  python -m jaxnav.sweep --config=configs/default.py --sweep=configs/sweeps/memory.py

Two runs, two datasets (the expert differs). A tenth of the CPU default's val windows
follow a perturbation and a third of the model's errors are there (error rate 0.55 against
0.11 elsewhere): with "flown" a random yaw or climb becomes a turn or climb the expert goes
on with whenever its hysteresis band allows, which the frames barely show.
"""


def get_sweep():
  return {"expert.memory": ["flown", "plan"]}
