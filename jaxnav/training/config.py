"""The `train` config section: how DroneActionNet learns, and every section a training run reads."""

from jaxnav.data import config as data_config
from jaxnav.data.episodes import split_of_episodes
from jaxnav.models.config import MODEL
from jaxnav import schema
from jaxnav.schema import POSITIVE, PROBABILITY, Bool, Choice, Field, Int, Num, Section
from jaxnav.sim.config import action_names, action_table

TEACHERS = ("expert", "rules", "guarded")
# The train fields that read the expert's stored scores (> 0: in use), and how they use them:
# labels from another teacher, or corrupted, have no scores that match them.
SCORE_FIELDS = {"score_temperature": "learns", "cost_weight": "prices actions by"}


def _check_inputs(cfg) -> list[str]:
  errors, t, d = [], cfg.train, cfg.data
  splits = {k: len(v) for k, v in split_of_episodes(d.num_episodes, d.split_fractions).items()}
  for name in ("train", "val"):
    if not splits[name]:
      errors.append(f"data.num_episodes = {d.num_episodes} with data.split_fractions = "
                    f"{tuple(d.split_fractions)} gives the {name} split no episode; a training "
                    "run needs train and val episodes: more episodes, or other fractions")
  if t.seq_len > d.steps_per_episode:
    errors.append(f"train.seq_len = {t.seq_len}: longer than an episode "
                  f"(data.steps_per_episode = {d.steps_per_episode}), so no window fits")
  elif splits["train"] and splits["train"] * (d.steps_per_episode - t.seq_len + 1) < t.batch_size:
    errors.append(f"train.batch_size = {t.batch_size}: the {splits['train']} train episodes hold "
                  f"at most {splits['train'] * (d.steps_per_episode - t.seq_len + 1)} windows of "
                  f"{t.seq_len} frames; a smaller batch or more episodes")
  if (cfg.model.memory_frames and cfg.camera.ring_pixels
      and cfg.camera.ring_directions not in (4, cfg.model.memory_directions)):
    errors.append(f"camera.ring_directions = {cfg.camera.ring_directions}: a model that "
                  "remembers reads the nearer of its memory's clearance and the ring's, so the "
                  f"ring needs 4 headings or the memory's {cfg.model.memory_directions} "
                  "(model.memory_directions)")
  for change in ("victim_change", "clearance_change"):
    if cfg.model[change] and t.seq_len < 2:
      errors.append(f"model.{change} = True needs train.seq_len >= 2 (the change is taken "
                    f"between the window's last two frames), got train.seq_len = {t.seq_len}")
  if cfg.model.clearance_change and not (cfg.model.memory_frames or cfg.camera.ring_pixels):
    errors.append("model.clearance_change = True reads the change of a clearance the model has "
                  "none of: set model.memory_frames > 0 or camera.ring_pixels > 0 (a ring)")
  m = cfg.model
  if m.ego_motion and not m.clearance_change:
    errors.append("model.ego_motion = True takes the drone's own motion out of the clearance's "
                  "change, which the model does not read: set model.clearance_change = True")
  if m.ego_motion and cfg.camera.ring_pixels and cfg.camera.ring_range_m != m.memory_range_m:
    errors.append(f"model.ego_motion = True tells a heading that sees something by its clearance "
                  f"below model.memory_range_m = {m.memory_range_m!r}, but the ring reports up to "
                  f"camera.ring_range_m = {cfg.camera.ring_range_m!r}; set them equal")
  for field, use in SCORE_FIELDS.items():
    value = t[field]
    if value > 0 and t.teacher != "expert":
      errors.append(f"train.{field} = {value!r} {use} the expert's scores; set train.teacher = "
                    f"\"expert\" (got {t.teacher!r}) or train.{field} = 0")
    if value > 0 and t.label_noise > 0:
      errors.append(f"train.{field} > 0 {use} the expert's scores, which train.label_noise "
                    "does not corrupt; set one of them to 0")
  if t.rules_prior > 0 and t.teacher != "expert":
    errors.append(f"train.rules_prior = {t.rules_prior!r} learns over the rules' action, which "
                  f"train.teacher = {t.teacher!r} makes the label itself; set one of them back")
  if t.rules_prior > 0 and cfg.model.prev_action_embed_dim:
    errors.append(f"train.rules_prior = {t.rules_prior!r}: the rules' action is taken with the "
                  "action flown before each stored frame, which a model fed its own predictions "
                  "(model.prev_action_embed_dim > 0) would not have flown; set "
                  "model.prev_action_embed_dim = 0 or train.rules_prior = 0")
  if t.mirror_prob > 0 and cfg.model.bird_headings:
    errors.append(f"train.mirror_prob = {t.mirror_prob!r}: the mirror does not flip the bird "
                  f"head's targets (model.bird_headings = {cfg.model.bird_headings}); set one of "
                  "them to 0")
  if t.mirror_prob > 0:
    from jaxnav.training import augment  # pylint: disable=import-outside-toplevel
    try:
      augment.mirror_permutation(action_table(cfg.sim), action_names(cfg.sim))
    except ValueError as e:
      errors.append(f"train.mirror_prob = {t.mirror_prob!r}: {e}")
  return errors


TRAIN = Section("train", "how it learns: Adam on T-frame windows, data-parallel over the devices", (
    Field("seq_len", 10, "T frames per window (1: the CNN-only ablation)", Int(1)),
    Field("batch_size", 32, "windows per optimizer step", Int(1)),
    Field("eval_batch_size", 256, "windows per validation or evaluation forward pass", Int(1)),
    Field("learning_rate", 1e-3, "Adam's (peak) learning rate", POSITIVE),
    Field("lr_schedule", "constant", '"cosine": decayed to 5% over train.epochs',
          Choice("constant", "cosine")),
    Field("average_decay", 0.0, "> 0: the run scores, keeps and flies the moving average of its "
          "parameters, this much of it kept per step (e.g. 0.999: about the last 1,000 steps); "
          "0: the trained parameters", Num(0, 1, open_hi=True)),
    Field("epochs", 20, "passes over the training windows", Int(1)),
    Field("steps_per_epoch", 0, "0: an epoch is one pass over the windows; > 0: at most this "
          "many steps, on a random subset of them (each epoch another)", Int(0)),
    Field("class_balance", "weights", '"weights": inverse-frequency CE; "sampling": balanced '
          'draws; "logit_adjust": the log prior added to the logits in the loss',
          Choice("none", "weights", "sampling", "logit_adjust")),
    Field("logit_adjust_tau", 1.0, '"logit_adjust": the prior\'s scale (0: plain CE)', Num(0)),
    Field("change_weight", 1.0, "loss weight of windows whose label differs from the action "
          "flown last (manoeuvre onsets; 1: plain)", POSITIVE),
    Field("bird_weight", 1.0, "loss weight of training windows whose last frame has a bird "
          "within train.bird_radius_m of the drone (the recorded birds: where the expert's "
          "dodges are; 1: plain)", POSITIVE),
    Field("bird_radius_m", 3.0, "how near a bird makes a window weigh train.bird_weight",
          POSITIVE),
    Field("bird_aux_weight", 5.0, "weight of the loss of the model's bird head "
          "(model.bird_headings > 0): the binary cross-entropy of its nearness to the recorded "
          "birds' (`labels.bird_nearness`; the part a head can learn is about 0.09 nats at "
          "weight 1 on the default's data, beside a cross-entropy near 1.7)", Num(0)),
    Field("bird_aux_range_m", 5.0, "the bird head's nearness: 1 - distance / this for the "
          "nearest bird within it in a heading, 0 where none is", POSITIVE),
    Field("prev_action_dropout", 0.25, "the action flown last is hidden (-1) on this fraction of "
          "training windows, so the model also reads the frames", PROBABILITY),
    Field("mirror_prob", 0.0, "windows flipped left-right (frames, victim dy, actions mirrored): "
          "the mirror world, where the expert mirrors too", PROBABILITY),
    Field("sensor_noise", False, "training windows' depth as the `sensor` section's camera "
          "would report it, new noise every step (augmentation; a ring's clearance stays as "
          "stored: its views are not)", Bool()),
    Field("teacher", "expert", 'whose labels every split is learned and scored on: "expert" '
          '(stored), "rules" (the rule-based pilot on each stored frame) or "guarded" (the '
          "rules' action unless the expert predicts it collides, then the expert's)",
          Choice(*TEACHERS)),
    Field("rules_prior", 0.0, "> 0: learn over the rule-based pilot, as the model flies over "
          "it (dagger.rules_prior): the loss and the val scores see its log-probabilities plus "
          "this many nats on the rules' action of each window's last frame (0: the model alone)",
          Num(0)),
    Field("score_temperature", 0.0, "0: learn the expert's label; > 0: the softmax of its "
          "scores of every action at this temperature (equally good actions share the target)",
          Num(0)),
    Field("cost_weight", 0.0, "> 0: the loss adds this times the expected cost of the flown "
          "distribution under the expert's scores (their max minus each action's: about "
          "expert.collision_penalty for an action predicted to crash)", Num(0)),
    Field("label_noise", 0.0, "fraction of training labels corrupted", PROBABILITY),
    Field("label_noise_mode", "random", '"random", or "target_motion" (the seed paper\'s '
          "labelling)", Choice("random", "target_motion")),
    Field("seed", 0, "model init, dropout, data order, label noise", Int(0)),
    Field("device_data_max_mb", 4096, "a split larger than this (MiB) stays in its memory-mapped "
          "shards and its batches are gathered on the host (0: always)", Num(0)),
    Field("prefetch_batches", 4, "host-gathered batches prepared ahead of the step, each by its "
          "own thread (0: none)", Int(0)),
    Field("data_parallel", True, "split each batch over every device (the batch sizes must "
          "divide by their count)", Bool()),
    Field("checkpoint_every_epochs", 1, "cadence of the latest checkpoint (the best is kept on "
          "every gain)", Int(1)),
), checks=(_check_inputs,))

# What a training run reads: its dataset's sections, the model and the train section.
SECTIONS = data_config.SECTIONS + (MODEL, TRAIN)


def validate(cfg):
  """Raises ConfigError naming every bad field of the sections a training run reads; returns cfg."""
  return schema.validate(cfg, SECTIONS)
