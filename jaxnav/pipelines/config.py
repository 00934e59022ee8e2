"""The `dagger` config section, and every section the pipelines (DAgger, sweeps) read."""

from jaxnav import schema
from jaxnav.schema import PROBABILITY, Choice, Field, Int, Section
from jaxnav.training import config as train_config

DAGGER = Section("dagger", "DAgger after training: the model flies, the expert labels where it went", (
    Field("rounds", 3, "each: the model flies the train scenes, the expert labels them, it "
          "trains on all", Int(0)),
    Field("episodes", 0, "train scenes flown per round (0: all of them)", Int(0)),
    Field("expert_prob", 0.0, "each step flies the expert's label instead with this probability",
          PROBABILITY),
    Field("epochs", 2, "epochs per round over all the frames so far (warm start)", Int(0)),
    Field("teacher", "same", 'whose labels the rounds learn: "same" (train.teacher\'s), "expert" '
          'or "rules"', Choice("same", *train_config.TEACHERS)),
    Field("fly_split", "val", 'whose scenes score every round in closed loop ("unseen": 200 '
          'scenes in no split; "none": no flights)', Choice("val", "test", "unseen", "none")),
))

SECTIONS = train_config.SECTIONS + (DAGGER,)


def validate(cfg):
  """Raises ConfigError naming every bad field of the sections the pipelines read; returns cfg."""
  return schema.validate(cfg, SECTIONS)
