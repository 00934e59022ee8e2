"""The pure, jitted Adam step on a batch of windows (Algorithm 1), and batched prediction.

`make_train_step` binds the step's hyperparameters (`StepConfig`) and, over several devices,
its shardings; the state is donated, so a step reuses its buffers.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxnav import models
from jaxnav.render import noise
from jaxnav.training import augment, labels, losses, metrics, parallel, windows
from jaxnav.training.state import KEY_IMPL, TrainState


@dataclasses.dataclass(frozen=True, eq=False)
class StepConfig:
  """The step's hyperparameters, bound once when it is made (`StepConfig.of` builds them from
  a config and the training split's labels).

  class_weights: (K,) loss weight per label (inverse frequency), or None.
  logit_prior: (K,) log class frequencies added to the logits inside the loss only (logit-
    adjusted loss, Menon et al. 2021): the model's own logits then rank classes as if they
    were balanced, without reweighting any sample.
  prev_action_dropout: fraction of windows whose action flown last is hidden (-1).
  mirror: (K,) the mirror permutation of the actions, used on mirror_prob of the windows.
  change_weight: the loss weight of windows whose label differs from the action flown last
    (the first frame of a manoeuvre, where the image has barely changed; 1 = plain).
  score_temperature: > 0: learn the softmax of the expert's scores at this temperature
    (stored beside each label) instead of the label alone.
  cost_weight: > 0: the loss adds this times the expected cost of the flown distribution
    under the expert's scores (`losses.expected_cost`), so actions predicted to crash are
    pushed down by what they cost, not like any other action that is not the label.
  sensor: a `sensor` config section: every window's depth passes through its model
    (render/noise.py, new noise every step); None: the stored depth.
  rules_prior: > 0: the model learns over the rule-based pilot, as it flies with
    `policies.rules_prior`: its log-probabilities plus this many nats on the rules' action of
    the window's last frame (the batch's `rules`) are what the loss scores.
  bird_aux_weight: the weight of the bird head's binary cross-entropy against the batch's
    `bird_nearness` (a model with `bird_headings`, a split with its targets; else unused).
  """
  seq_len: int
  class_weights: np.ndarray | None = None
  logit_prior: np.ndarray | None = None
  prev_action_dropout: float = 0.0
  mirror: np.ndarray | None = None
  mirror_prob: float = 0.0
  change_weight: float = 1.0
  score_temperature: float = 0.0
  cost_weight: float = 0.0
  sensor: object = None
  max_range_m: float = 12.0
  rules_prior: float = 0.0
  bird_aux_weight: float = 0.0

  @classmethod
  def of(cls, train_cfg, train_labels: np.ndarray, names: list[str], table: np.ndarray,
         sensor=None, max_range_m: float = 12.0):
    """The step of `train_cfg` on a split whose window labels are train_labels; names and
    table: the action names and commands in label order."""
    t, k = train_cfg, len(names)
    return cls(
        seq_len=t.seq_len,
        class_weights=labels.class_weights(train_labels, k) if t.class_balance == "weights" else None,
        logit_prior=(t.logit_adjust_tau * labels.log_prior(train_labels, k)
                     if t.class_balance == "logit_adjust" else None),
        prev_action_dropout=float(t.prev_action_dropout),
        mirror=augment.mirror_permutation(table, names) if t.mirror_prob > 0 else None,
        mirror_prob=float(t.mirror_prob), change_weight=float(t.change_weight),
        score_temperature=float(t.score_temperature), cost_weight=float(t.cost_weight),
        sensor=sensor if t.sensor_noise else None, max_range_m=float(max_range_m),
        rules_prior=float(t.rules_prior), bird_aux_weight=float(t.bird_aux_weight))


def model_inputs(model, batch):
  """A batch's raw inputs through the model's input contract: uint16 depth (B, T, H, W) mm ->
  float (B, T, H, W, 1) in [0, 1]; victim, prev_action, odometry and the remembered clearance
  (None where the split has none) as is."""
  return (model.depth01(batch["depth_mm"])[..., None], batch["victim"], batch["prev_action"],
          batch["odometry"], batch.get("clearance"))


def train_step(state: TrainState, batch, *, model, tx, class_weights=None,
               prev_action_dropout: float = 0.0, mirror=None, mirror_prob: float = 0.0,
               logit_prior=None, change_weight: float = 1.0, score_temperature: float = 0.0,
               cost_weight: float = 0.0, sensor=None, max_range_m: float = 12.0,
               rules_prior: float = 0.0, bird_aux_weight: float = 0.0):
  """One Adam step on a batch {depth_mm (B,T,H,W) uint16, victim (B,T,4), prev_action (B,),
  odometry (B,6), label (B,)[, scores (B,K)][, rules (B,)][, weight (B,)][, bird_nearness
  (B,H)]} (the keyword arguments: `StepConfig`).

  Returns (new state, {'loss', 'accuracy'}) and is pure: jit it with the state donated.
  """
  rng, dropout_key, hide_key = jax.random.split(
      jax.random.wrap_key_data(state.rng, impl=KEY_IMPL), 3)
  if sensor is not None:
    batch = dict(batch, depth_mm=noise.corrupt_mm(jax.random.fold_in(hide_key, 2),
                                                  batch["depth_mm"], sensor, max_range_m))
  depth, victim, prev_action, odometry, clearance = model_inputs(model, batch)
  label = batch["label"]
  sample_weights = batch.get("weight")   # (B,) the split's loss weights (a bird near), or None
  if change_weight != 1.0:   # before the flown action is hidden; mirroring keeps (in)equality
    onset = jnp.where((prev_action >= 0) & (label != prev_action), change_weight, 1.0)
    sample_weights = onset if sample_weights is None else sample_weights * onset
  if prev_action_dropout > 0:   # teach the "not known" input (-1): recorded frames, first frames
    hide = jax.random.uniform(hide_key, prev_action.shape) < prev_action_dropout
    prev_action = jnp.where(hide, -1, prev_action)
  per_action = {}     # (B, K) a value per action, mirrored with the actions
  if score_temperature > 0 or cost_weight > 0:
    per_action["scores"] = batch["scores"]
  if rules_prior:
    per_action["rules"] = jax.nn.one_hot(batch["rules"], model.spec.num_actions)
  if mirror is not None and mirror_prob > 0:
    mirrored = augment.mirror_batch(
        jax.random.fold_in(hide_key, 1), depth, victim, prev_action, odometry, label, mirror,
        mirror_prob, per_action, clearance)
    (depth, victim, prev_action, odometry, label), per_action = mirrored[:5], mirrored[5]
    clearance = mirrored[6] if clearance is not None else None
  scores = per_action.get("scores")
  birds = batch.get("bird_nearness") if model.spec.bird_headings and bird_aux_weight > 0 else None
  sow = {} if birds is None else dict(mutable=[models.BIRDS[0]])   # the bird head's logits

  def loss_fn(params):
    out = model.apply({"params": params}, depth, victim, prev_action, odometry, train=True,
                      clearance=clearance, rngs={"dropout": dropout_key}, method="unrolled",
                      **sow)
    logits, sown = out if sow else (out, None)
    if rules_prior:   # what the model flies over the rules (`models.over_prior`)
      logits = models.over_prior(logits, rules_prior * per_action["rules"])
    fitted = logits if logit_prior is None else logits + logit_prior
    if score_temperature > 0:
      targets = losses.score_targets(scores, score_temperature)
      loss = losses.weighted_soft_cross_entropy(fitted, targets, label, class_weights,
                                                sample_weights)
    else:
      loss = losses.weighted_cross_entropy(fitted, label, class_weights, sample_weights)
    if cost_weight > 0:   # the cost of what flies: the logits without the loss-only prior
      loss += cost_weight * losses.expected_cost(logits, scores, label, class_weights,
                                                 sample_weights)
    if birds is not None:   # where the birds are, from the hidden layer the actions are read from
      guess = sown[models.BIRDS[0]][models.BIRDS[1]][0]
      loss += bird_aux_weight * jnp.mean(optax.sigmoid_binary_cross_entropy(guess, birds))
    return loss, logits

  (loss, logits), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
  updates, opt_state = tx.update(grads, state.opt_state, state.params)
  params = optax.apply_updates(state.params, updates)
  acc = jnp.mean(jnp.argmax(logits, -1) == label)
  new = TrainState(params=params, opt_state=opt_state, step=state.step + 1,
                   rng=jax.random.key_data(rng))
  return new, dict(loss=loss, accuracy=acc)


def make_train_step(model, tx, hp: StepConfig, indexed: bool = True, mesh=None):
  """The jitted step with hp bound. indexed=True: step(state, data, idx) gathers the windows
  on the device from a split held there; indexed=False: step(state, batch) on a host-gathered
  batch.

  mesh: a `parallel.data_mesh`; the state and data then come replicated and idx / batch
  sharded on 'data' (`parallel.replicate`, `parallel.shard_batch`), and each device gathers
  and runs its share of the windows. None: one device.
  """
  as_jnp = lambda x: None if x is None else jnp.asarray(x, jnp.float32)
  step = functools.partial(train_step, model=model, tx=tx, class_weights=as_jnp(hp.class_weights),
                           prev_action_dropout=hp.prev_action_dropout,
                           mirror=None if hp.mirror is None else np.asarray(hp.mirror, np.int32),
                           mirror_prob=hp.mirror_prob, change_weight=hp.change_weight,
                           logit_prior=as_jnp(hp.logit_prior),
                           score_temperature=hp.score_temperature,
                           cost_weight=hp.cost_weight, sensor=hp.sensor,
                           max_range_m=hp.max_range_m, rules_prior=hp.rules_prior,
                           bird_aux_weight=hp.bird_aux_weight)
  seq_len = hp.seq_len
  if mesh is None:
    if indexed:
      return jax.jit(lambda state, data, idx: step(state, windows.gather(data, idx, seq_len)),
                     donate_argnums=0)
    return jax.jit(step, donate_argnums=0)
  repl, rows = parallel.replicated(mesh), parallel.batch_sharded(mesh)
  if indexed:
    return jax.jit(lambda state, data, idx: step(state, _gather_rows(data, idx, seq_len, rows)),
                   in_shardings=(repl, repl, rows), out_shardings=(repl, repl), donate_argnums=0)
  return jax.jit(step, in_shardings=(repl, rows), out_shardings=(repl, repl), donate_argnums=0)


def _gather_rows(data, idx, seq_len: int, rows):
  """The windows of idx, kept split along the batch like idx (where each device gathers)."""
  return jax.lax.with_sharding_constraint(windows.gather(data, idx, seq_len), rows)


def make_predict(model, seq_len: int, indexed: bool = True, mesh=None, rules_prior: float = 0.0):
  """Jitted logits: predict(params, data, idx) (device split) or predict(params, batch).

  mesh: as in `make_train_step` (params and data replicated, idx / batch sharded); the
  logits come back replicated, readable on every process. rules_prior > 0: the scores of the
  model flown over the rules (`models.over_prior`, the batch's `rules`) instead of its logits.
  """

  def logits_of(params, batch):
    depth, victim, prev_action, odometry, clearance = model_inputs(model, batch)
    logits = model.apply({"params": params}, depth, victim, prev_action, odometry, train=False,
                         clearance=clearance, method="unrolled")
    if not rules_prior:
      return logits
    return models.over_prior(logits, rules_prior * jax.nn.one_hot(batch["rules"], logits.shape[-1]))

  if mesh is None:
    if indexed:
      return jax.jit(lambda params, data, idx: logits_of(params, windows.gather(data, idx, seq_len)))
    return jax.jit(logits_of)
  repl, rows = parallel.replicated(mesh), parallel.batch_sharded(mesh)
  if indexed:
    return jax.jit(lambda params, data, idx: logits_of(params, _gather_rows(data, idx, seq_len, rows)),
                   in_shardings=(repl, repl, rows), out_shardings=repl)
  return jax.jit(logits_of, in_shardings=(repl, rows), out_shardings=repl)


def predict_split(predict, params, split: windows.Split, batch_size: int,
                  mesh=None) -> np.ndarray:
  """(num_windows, K) float32 logits of every window of a split, in window order.

  mesh: the one `predict` was made with; batches are then a multiple of its device count.
  """
  if split.num_windows == 0:
    raise ValueError(f"the split has no {split.seq_len}-frame windows")
  n = parallel.num_devices(mesh)
  batch_size = min(batch_size, -(-split.num_windows // n) * n)
  idx, mask = windows.eval_batches(split, batch_size)
  outs = [predict(params, *args) for args in split.iter_batch_args(idx, mesh)]
  logits = np.concatenate([np.asarray(o) for o in outs])
  return logits[mask.ravel()]


def evaluate_split(predict, params, split: windows.Split, batch_size: int, num_classes: int,
                   mesh=None):
  """(logits, confusion, accuracy, macro-F1, mean CE) on the split's true labels."""
  logits = predict_split(predict, params, split, batch_size, mesh)
  y = split.true_labels[split.ends]
  pred = np.argmax(logits, -1)
  cm = metrics.confusion_matrix(y, pred, num_classes)
  z = logits - logits.max(-1, keepdims=True)
  logp = z - np.log(np.exp(z).sum(-1, keepdims=True))
  ce = float(-np.mean(logp[np.arange(y.shape[0]), y]))
  return logits, cm, metrics.accuracy(y, pred), metrics.macro_f1(cm), ce
