"""What closes the paper config's generalisation gap (23 training scenes): left-right mirror
augmentation (`train.mirror_prob`) and stronger dropout, on the paper's own setup.

  python -m jaxnav.sweep --config=configs/paper.py --sweep=configs/sweeps/paper_recipe.py

Three runs on one shared dataset.
"""


def get_sweep():
  return [{"train.mirror_prob": 0.0},
          {"train.mirror_prob": 0.5},
          {"train.mirror_prob": 0.5, "model.dropout": 0.3}]
