"""Training of DroneActionNet: windows on device, a jitted Adam step, metrics, Orbax checkpoints."""

from __future__ import annotations

import math

from jaxnav import config as jconfig

CLASS_BALANCE = ("none", "weights", "sampling", "logit_adjust")
LABEL_NOISE_MODES = ("random", "target_motion")
LR_SCHEDULES = ("constant", "cosine")
FLY_SPLITS = ("val", "test", "unseen", "none")
TEACHERS = ("expert", "rules")


def validate_train_config(cfg) -> None:
  """Raises ConfigError listing every bad `train` and `dagger` field (the rest is
  `jaxnav.config.validate`)."""
  t = cfg.train
  errors = []

  def need(field, ok, what):
    if not ok:
      errors.append(f"train.{field} = {t[field]!r}: {what}")

  def is_int(v):
    return isinstance(v, int) and not isinstance(v, bool)

  def is_num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

  for f in ("seq_len", "batch_size", "eval_batch_size", "epochs", "checkpoint_every_epochs"):
    need(f, is_int(t[f]) and t[f] >= 1, "must be an integer >= 1")
  need("seed", is_int(t.seed) and t.seed >= 0, "must be an integer >= 0")
  need("learning_rate", is_num(t.learning_rate) and t.learning_rate > 0, "must be a positive number")
  need("device_data_max_mb", is_num(t.device_data_max_mb) and t.device_data_max_mb >= 0,
       "must be a number of MiB >= 0 (0 = always gather on the host)")
  need("prefetch_batches", is_int(t.prefetch_batches) and t.prefetch_batches >= 0,
       "must be an integer >= 0 (batches gathered ahead of the step; 0 = none)")
  need("data_parallel", isinstance(t.data_parallel, bool), "must be True or False")
  need("class_balance", t.class_balance in CLASS_BALANCE, f"must be one of {CLASS_BALANCE}")
  need("logit_adjust_tau", is_num(t.logit_adjust_tau) and t.logit_adjust_tau >= 0,
       "must be a number >= 0")
  need("lr_schedule", t.lr_schedule in LR_SCHEDULES, f"must be one of {LR_SCHEDULES}")
  need("prev_action_dropout", is_num(t.prev_action_dropout) and 0.0 <= t.prev_action_dropout <= 1.0,
       "must be a fraction in [0, 1]")
  need("change_weight", is_num(t.change_weight) and 0 < t.change_weight < math.inf,
       "must be a positive number (1 = every window weighs the same)")
  need("mirror_prob", is_num(t.mirror_prob) and 0.0 <= t.mirror_prob <= 1.0,
       "must be a probability in [0, 1]")
  if is_num(t.mirror_prob) and t.mirror_prob > 0:
    from jaxnav.training import windows  # pylint: disable=import-outside-toplevel
    try:
      windows.mirror_permutation(jconfig.action_table(cfg), jconfig.action_names(cfg))
    except ValueError as e:
      errors.append(f"train.mirror_prob = {t.mirror_prob!r}: {e}")
  need("teacher", t.teacher in TEACHERS, f"must be one of {TEACHERS}")
  need("label_noise", is_num(t.label_noise) and 0.0 <= t.label_noise <= 1.0,
       "must be a fraction in [0, 1]")
  need("label_noise_mode", t.label_noise_mode in LABEL_NOISE_MODES,
       f"must be one of {LABEL_NOISE_MODES}")
  if bool(cfg.model.get("victim_change")) and is_int(t.seq_len) and t.seq_len < 2:
    errors.append(f"model.victim_change = True needs train.seq_len >= 2 (the change is taken "
                  f"between the window's last two frames), got train.seq_len = {t.seq_len}")
  d = cfg.dagger
  for f in ("rounds", "episodes", "epochs"):
    if not (is_int(d[f]) and d[f] >= 0):
      errors.append(f"dagger.{f} = {d[f]!r}: must be an integer >= 0"
                    + (" (0: every train scene)" if f == "episodes" else ""))
  if not (is_num(d.expert_prob) and 0.0 <= d.expert_prob <= 1.0):
    errors.append(f"dagger.expert_prob = {d.expert_prob!r}: must be a probability in [0, 1]")
  if d.teacher not in ("same",) + TEACHERS:
    errors.append(f"dagger.teacher = {d.teacher!r}: must be one of {('same',) + TEACHERS}")
  if d.fly_split not in FLY_SPLITS:
    errors.append(f"dagger.fly_split = {d.fly_split!r}: must be one of {FLY_SPLITS}")
  if errors:
    raise jconfig.ConfigError("invalid config:\n  " + "\n  ".join(errors))


def validate_all(cfg) -> None:
  """The whole config: schema, data and model fields (jaxnav.config), then the train fields."""
  jconfig.validate(cfg)
  validate_train_config(cfg)
