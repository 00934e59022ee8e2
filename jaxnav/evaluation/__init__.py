"""How well a trained run does on recorded windows: the evaluation report and its figures."""
