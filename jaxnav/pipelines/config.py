"""The `dagger` config section, and every section the pipelines (DAgger, sweeps) read."""

from jaxnav import schema
from jaxnav.schema import PROBABILITY, Bool, Choice, Field, Int, Num, Section
from jaxnav.training import config as train_config

CHOOSE_BY = ("val", "tune")   # flights a round may be chosen by (never "test" or "unseen")


def _check_over_rules(cfg) -> list[str]:
  d, t = cfg.dagger, cfg.train
  if d.record_over_rules and not d.rules_prior:
    return ["dagger.record_over_rules flies the rounds over the rules with dagger.rules_prior; "
            "set dagger.rules_prior > 0 (e.g. 4) or record_over_rules = False"]
  if t.rules_prior and d.rules_prior != t.rules_prior:
    return [f"train.rules_prior = {t.rules_prior!r} trains the model to be flown over the rules "
            f"at that weight, but dagger.rules_prior = {d.rules_prior!r} flies it at another; "
            "set them equal"]
  if d.choose_by == "over_rules" and not d.rules_prior:
    return ['dagger.choose_by = "over_rules" chooses the rounds by the model flown over the '
            'rules, which dagger.rules_prior = 0 does not fly; set dagger.rules_prior > 0 '
            '(e.g. 2) or choose_by = "recorded"']
  return []


def _check_veto(cfg) -> list[str]:
  if cfg.dagger.veto and not (cfg.camera.ring_pixels or cfg.model.memory_frames):
    return ["dagger.veto keeps the model from scenery its ring or memory shows, and this run "
            "has neither; set camera.ring_pixels > 0 (e.g. 8) or model.memory_frames > 0, or "
            "dagger.veto = False"]
  return []


def _check_teacher(cfg) -> list[str]:
  d, t = cfg.dagger, cfg.train
  if d.teacher in ("same", "expert"):
    return []
  return [f"dagger.teacher = {d.teacher!r} labels the rounds, but train.{field} = {t[field]!r} "
          f"{use} the expert's scores; set dagger.teacher = \"expert\" or train.{field} = 0"
          for field, use in train_config.SCORE_FIELDS.items() if t[field] > 0]


def _check_patience(cfg) -> list[str]:
  d = cfg.dagger
  if d.patience and d.fly_rounds != "all":
    return [f"dagger.patience = {d.patience} stops the rounds by their flights; set "
            f"dagger.fly_rounds = \"all\" (got {d.fly_rounds!r})"]
  if d.patience and d.fly_split not in CHOOSE_BY:
    return [f"dagger.patience = {d.patience}: rounds are stopped by flights one may choose "
            f"by; set dagger.fly_split to \"val\" or \"tune\" (got {d.fly_split!r}) or "
            "dagger.patience = 0"]
  return []


DAGGER = Section("dagger", "DAgger after training: the model flies, the expert labels where it went", (
    Field("rounds", 3, "each: the model flies the train scenes, the expert labels them, it "
          "trains on all", Int(0)),
    Field("episodes", 0, "scenes flown per round (0: as many as the train split holds)", Int(0)),
    Field("scenes", "train", 'which scenes a round flies: "train" (the dataset\'s train split, '
          'every round) or "fresh" (new scenes every round, in no dataset and never flown by a '
          'report: data/episodes.py)', Choice("train", "fresh")),
    Field("expert_prob", 0.0, "each step of round 1 flies the expert's label instead with this "
          "probability", PROBABILITY),
    Field("expert_decay", 1.0, "... and round r with expert_prob * expert_decay ** (r - 1)",
          PROBABILITY),
    Field("epochs", 2, "epochs per round over all the frames so far (warm start)", Int(0)),
    Field("steps_per_epoch", 0, "0: a round's epoch is a pass over all the frames so far; > 0: "
          "at most this many steps of it (the cost of a round stays flat as frames pile up)",
          Int(0)),
    Field("fly_rounds", "all", '"all": every round flies fly_split; "last": only round 0 and the '
          'last (saves the flights in between; no round can be chosen or stopped by them)',
          Choice("all", "last")),
    Field("teacher", "same", 'whose labels the rounds learn: "same" (train.teacher\'s), or one of '
          'train.teacher\'s choices', Choice("same", *train_config.TEACHERS)),
    Field("fly_split", "val", 'whose scenes score every round in closed loop ("tune": 200 '
          'scenes in no dataset to choose by; "unseen": 200 to report; "none": no flights); '
          'with "val" or "tune" the best round is the one that flew best', Choice(
              "val", "test", "tune", "unseen", "none")),
    Field("rules_prior", 0.0, "every flight of a round's model over fly_split also flies it "
          'over the rule-based pilot, as "model+rules": this many nats added to the log-'
          "probability of the rules' action on the same frame (0: not flown; "
          "rollout/policies.rules_prior)", Num(0)),
    Field("record_over_rules", False, "each round records the model flown over the rules "
          "(rules_prior) instead of the model alone: the expert labels the states that pilot "
          "reaches, and its flights choose and stop the rounds", Bool()),
    Field("veto", False, "the model's flights over fly_split (alone and over the rules), and "
          "jaxnav.fly's unless told otherwise, make no level move toward scenery nearer than "
          "expert.backoff_m in its ring's or memory's clearance (the rules' own veto: "
          "rollout/policies.clearance_veto); the rounds record the model without it", Bool()),
    Field("choose_by", "recorded", 'which flights over fly_split choose the best round and '
          'stop the rounds: "recorded" (the pilot the rounds record: the model alone, or over '
          'the rules with record_over_rules) or "over_rules" (the model over the rules, '
          'rules_prior: the pilot a report names first where rules_prior > 0)',
          Choice("recorded", "over_rules")),
    Field("patience", 0, "stop after this many rounds in a row without a better flight over "
          'fly_split (0: fly every round; needs fly_split "val" or "tune")', Int(0)),
), checks=(_check_patience, _check_over_rules, _check_veto, _check_teacher))

SECTIONS = train_config.SECTIONS + (DAGGER,)


def validate(cfg):
  """Raises ConfigError naming every bad field of the sections the pipelines read; returns cfg."""
  return schema.validate(cfg, SECTIONS)
