"""The training loop: dataset -> device windows -> epochs of jitted steps -> metrics and checkpoints."""

from __future__ import annotations

import json
import math
import pathlib
import time

import ml_collections
import numpy as np
from tqdm import tqdm

from jaxnav import config as jconfig
from jaxnav import models
from jaxnav.data import dataset, shards
from jaxnav.data.generate import generate
from jaxnav.infer import streaming
from jaxnav.training import checkpoint, metrics, parallel, validate_all, windows
from jaxnav.training import state as tstate

METRICS_FILE = "metrics.jsonl"
INFO_FILE = "train_info.json"


class TrainingDiverged(FloatingPointError):
  """The loss became NaN/inf; the message names the step. The last good checkpoint is kept."""


def prepare_dataset(cfg, workdir, progress: bool = True) -> pathlib.Path:
  """DIR/dataset, generated first when absent; DataError when it was made with another config."""
  out = pathlib.Path(workdir) / "dataset"
  if not (out / dataset.MANIFEST).is_file() and progress:
    print(f"no dataset in {out}: generating it first")
  generate(cfg, out, progress=progress)
  return out


def with_dataset(cfg, man: dict) -> ml_collections.ConfigDict:
  """A copy of cfg with model.num_actions set from the dataset's action table."""
  cfg = ml_collections.ConfigDict(cfg.to_dict())
  cfg.model.num_actions = len(man["action_names"])
  return cfg


def action_table(cfg, names: list[str]) -> np.ndarray:
  """(K, 4) vx, vy, vz, yaw rate of the actions in label order."""
  table = jconfig.action_table(cfg)
  order = jconfig.action_names(cfg)
  return table[[order.index(n) for n in names]]


def rules_labels(cfg, frames: dict, progress: bool = False) -> np.ndarray:
  """(N,) int32 the rule-based pilot's action on every frame of a split, given the action
  flown into it (`jaxnav.infer.baseline.label_frames`): the labels of train.teacher = "rules",
  a teacher that knows only what the model sees."""
  from jaxnav.infer import baseline  # pylint: disable=import-outside-toplevel
  from jaxnav.sim.env import Env  # pylint: disable=import-outside-toplevel
  return baseline.label_frames(Env(cfg), frames, windows.previous_actions(frames),
                               progress=progress)


def load_splits(cfg, data_dir, names, splits=("train", "val"), noisy_train: bool = True,
                extra_train=(), mesh=None, progress: bool = False):
  """{split: windows.Split}, training labels corrupted by train.label_noise when noisy_train.

  Every split's labels are train.teacher's: the stored expert's, or the rules' on each frame.
  extra_train: more recordings (DAgger rounds) whose train frames join the train split.
  mesh: a `parallel.data_mesh`: splits held on the device are put whole on each of its devices.
  progress: a bar while the rules label a split.
  """
  out = {}
  for name in splits:
    frames = dataset.load_split(data_dir, name, mapped=True)   # depth read when needed
    if name == "train" and extra_train:
      frames = dataset.concat_recordings(
          [frames] + [dataset.load_split(d, "train", mapped=True) for d in extra_train],
          cfg.data.num_episodes)
    if cfg.train.teacher == "rules":
      frames = dict(frames, label=rules_labels(cfg, frames, progress))
    labels = None
    if name == "train" and noisy_train:
      labels = windows.noisy_labels(frames["label"], frames["victim"], action_table(cfg, names),
                                    cfg.train.label_noise, cfg.train.label_noise_mode,
                                    cfg.train.seed)
    on_device = windows.split_bytes(frames) <= cfg.train.device_data_max_mb * 2**20
    out[name] = windows.Split(frames, cfg.train.seq_len, labels=labels, on_device=on_device,
                              put=lambda x: parallel.replicate(x, mesh),
                              prefetch=cfg.train.prefetch_batches)
  return out


def evaluate_split(predict, params, split: windows.Split, batch_size: int, num_classes: int,
                   mesh=None):
  """(logits, confusion, accuracy, macro-F1, mean CE) on the split's true labels."""
  logits = tstate.predict_split(predict, params, split, batch_size, mesh)
  y = split.true_labels[split.ends]
  pred = np.argmax(logits, -1)
  cm = metrics.confusion_matrix(y, pred, num_classes)
  z = logits - logits.max(-1, keepdims=True)
  logp = z - np.log(np.exp(z).sum(-1, keepdims=True))
  ce = float(-np.mean(logp[np.arange(y.shape[0]), y]))
  return logits, cm, metrics.accuracy(y, pred), metrics.macro_f1(cm), ce


def read_metrics(path: pathlib.Path) -> list[dict]:
  """The epochs of a metrics.jsonl file (empty when it does not exist).

  A last line without its newline was cut by a kill while being written: it is left out (its
  epoch comes after the last checkpoint, so a resume redoes it). Any other damaged line is a
  DataError naming the file and line.
  """
  if not path.is_file():
    return []
  lines = path.read_bytes().split(b"\n")
  out = []
  for i, line in enumerate(lines, 1):
    if not line.strip():
      continue
    try:
      record = json.loads(line)
    except ValueError as e:         # JSONDecodeError, UnicodeDecodeError
      if i == len(lines):           # no newline after it
        break
      raise shards.DataError(f"line {i} of '{path}' is damaged ({e}); delete that line (its epoch's "
                      "metrics are lost, the checkpoints are not affected) and rerun") from e
    if not isinstance(record, dict) or "epoch" not in record:
      raise shards.DataError(f"line {i} of '{path}' is not an epoch's metrics; delete that line and rerun")
    out.append(record)
  return out


def _print_histogram(info: dict) -> None:
  names = info["action_names"]
  cols = list(info["label_histogram"])
  w = max(len(n) for n in names)
  print(f"{'action':<{w}}  " + "  ".join(f"{c:>11}" for c in cols) + "  class weight")
  for i, n in enumerate(names):
    row = "  ".join(f"{info['label_histogram'][c][n]:11d}" for c in cols)
    print(f"{n:<{w}}  {row}  {info['class_weights'][i]:12.3f}")


def run_info(cfg, names, train_split, val_split, weights) -> dict:
  """What train_info.json records: window counts, label histograms, class weights."""
  t, k = cfg.train, len(names)
  hist = {"train": windows.histogram(train_split.true_labels[train_split.ends], names),
          "val": windows.histogram(val_split.true_labels[val_split.ends], names)}
  if t.label_noise > 0:
    hist["train_noisy"] = windows.histogram(train_split.labels[train_split.ends], names)
  return dict(action_names=names, class_balance=t.class_balance,
              class_weights=weights.tolist() if t.class_balance == "weights" else [1.0] * k,
              windows=dict(train=train_split.num_windows, val=val_split.num_windows),
              data_on_device=dict(train=train_split.on_device, val=val_split.on_device),
              label_histogram=hist)


def train_epoch(step_fn, state, split: windows.Split, batches: np.ndarray, first_step: int,
                bar, mesh=None) -> tuple[tstate.TrainState, float, float]:
  """Runs the epoch's batches; returns (state, mean loss, mean accuracy).

  The metrics of step s are read while step s+1 runs, and a split on the host is gathered
  `split.prefetch` batches ahead, so the host never stalls the device; a non-finite loss raises
  TrainingDiverged naming its step (1-based, counted over the run).
  mesh: the one step_fn was made with; each batch is then split over its devices.
  """
  sums = np.zeros(2)
  t0 = time.time()
  pending = None

  def consume(out, at_step):
    loss, acc = float(out["loss"]), float(out["accuracy"])
    if not math.isfinite(loss):
      raise TrainingDiverged(f"loss is {loss} at step {at_step}")
    sums[:] += (loss, acc)
    return loss, acc

  for b, args in enumerate(split.iter_batch_args(batches, mesh)):
    state, out = step_fn(state, *args)
    if pending is not None:
      loss, acc = consume(*pending)
      bar.set_postfix(loss=f"{loss:.3f}", acc=f"{acc:.3f}",
                      steps_per_s=f"{bar.n / max(time.time() - t0, 1e-9):.1f}")
    bar.update(1)
    pending = (out, first_step + b + 1)
  consume(*pending)
  return state, sums[0] / batches.shape[0], sums[1] / batches.shape[0]


def train(cfg, workdir, progress: bool = True, extra_train=(), init_params=None) -> dict:
  """Trains (or resumes) the run of cfg in workdir.

  Args:
    cfg: a full jaxnav config (`jaxnav.config.defaults()` plus changes).
    workdir: DIR; the dataset is DIR/dataset (generated first when missing), metrics go to
      DIR/metrics.jsonl, checkpoints to DIR/checkpoints.
    progress: tqdm bars and printed summaries.
    extra_train: directories of more recorded frames (DAgger rounds, `jaxnav.training.dagger`)
      whose train split joins DIR/dataset's.
    init_params: parameters to start from instead of train.seed's initialisation (a warm
      start); ignored when the run resumes from its own checkpoint.

  Returns:
    {'epoch', 'step', 'final': last epoch's metrics, 'best': best epoch's metrics,
     'state': the final TrainState}.
  """
  validate_all(cfg)
  mesh = parallel.data_mesh(cfg.train.data_parallel)
  parallel.check_batch_sizes(cfg.train, parallel.num_devices(mesh))
  workdir = pathlib.Path(workdir)
  workdir.mkdir(parents=True, exist_ok=True)
  data_dir = prepare_dataset(cfg, workdir, progress)
  man = dataset.manifest(data_dir)
  names = list(man["action_names"])
  cfg = with_dataset(cfg, man)
  checkpoint.write_run_files(workdir, cfg, names)
  t = cfg.train
  max_range_m = float(man["camera"]["max_range_m"])

  splits = load_splits(cfg, data_dir, names, extra_train=extra_train, mesh=mesh, progress=progress)
  train_split, val_split = splits["train"], splits["val"]
  for name, s in splits.items():
    if s.num_windows == 0:
      raise jconfig.ConfigError(f"the {name} split has no {t.seq_len}-frame windows; "
                                "lower train.seq_len")
  weights = windows.class_weights(train_split.labels[train_split.ends], len(names))
  mirror = windows.mirror_permutation(jconfig.action_table(cfg), names) if t.mirror_prob > 0 else None
  info = run_info(cfg, names, train_split, val_split, weights)

  model = models.build_model(cfg.model)
  tx = tstate.make_optimizer(t.learning_rate, t.lr_schedule,
                             t.epochs * windows.steps_per_epoch(train_split, t.batch_size))
  state = tstate.create_train_state(model, tx, t.seq_len, cfg.camera.height, cfg.camera.width,
                                    t.seed)
  if init_params is not None:
    state = state.replace(params=init_params, opt_state=tx.init(init_params))
  info["num_params"] = models.count_params(state.params)
  info["extra_train"] = [str(d) for d in extra_train]
  info["devices"] = parallel.num_devices(mesh)
  shards.write_json(workdir / INFO_FILE, info, sort_keys=False)
  ckpt = checkpoint.Checkpointer(workdir)
  restored = ckpt.restore_latest(state)
  meta = dict(epoch=0, step=0, best_epoch=0, best=None)
  if restored is not None:
    state, meta = restored
  state = parallel.replicate(state, mesh)
  ckpt.drop_best_after(int(meta["step"]))
  start = int(meta["epoch"])
  metrics_path = workdir / METRICS_FILE
  history = [m for m in read_metrics(metrics_path) if m["epoch"] <= start]
  # atomic: a kill while it is rewritten must not lose the epochs already logged
  shards.atomic_write(metrics_path, "".join(json.dumps(m) + "\n" for m in history).encode())
  if progress:
    print(f"{info['num_params']:,} parameters; {train_split.num_windows} train / "
          f"{val_split.num_windows} val windows of {t.seq_len} frames; "
          f"{'resuming after epoch ' + str(start) if start else 'from scratch'}"
          + (f"; data-parallel over {mesh.size} devices" if mesh is not None else ""))
    _print_histogram(info)

  step_fn = tstate.make_train_step(model, tx, max_range_m, t.seq_len,
                                   weights if t.class_balance == "weights" else None,
                                   indexed=train_split.on_device,
                                   prev_action_dropout=t.prev_action_dropout,
                                   mirror=mirror, mirror_prob=t.mirror_prob,
                                   change_weight=t.change_weight,
                                   logit_prior=t.logit_adjust_tau * windows.log_prior(
                                       train_split.labels[train_split.ends], len(names))
                                   if t.class_balance == "logit_adjust" else None,
                                   mesh=mesh)
  predict = tstate.make_predict(model, max_range_m, t.seq_len, indexed=val_split.on_device,
                                mesh=mesh)
  # Fed its own predictions as the action flown last, what a policy would have. A model
  # without that input gets the windowed logits from the stream too (tested), so its fed-
  # back scores are the windowed ones and the stream is not run.
  fed_back = bool(model.prev_action_embed_dim)
  if fed_back:
    stream_fn = streaming.make_stream_fn(model, t.seq_len)
    val_streams, val_y = tstate.EpisodeStreams(val_split), val_split.true_labels[val_split.ends]
  best_f1 = -math.inf if meta.get("best") is None else meta["best"]["val/macro_f1"]
  step = saved_step = int(meta["step"])
  last = history[-1] if history else None
  try:
    for epoch in range(start + 1, t.epochs + 1):
      batches = windows.epoch_batches(train_split, t.batch_size, epoch, t.seed, t.class_balance)
      t0 = time.time()
      with tqdm(total=batches.shape[0], desc=f"epoch {epoch}/{t.epochs}", disable=not progress,
                leave=False, unit="step") as bar:
        try:
          state, loss, acc = train_epoch(step_fn, state, train_split, batches, step, bar, mesh)
        except TrainingDiverged as e:
          raise TrainingDiverged(f"{e} (epoch {epoch}); stopping. The last good checkpoint "
                                 f"(step {saved_step}) is kept in {checkpoint.ckpt_dir(workdir)}"
                                 ) from None
      step += batches.shape[0]
      train_s = time.time() - t0
      _, _, val_acc, val_f1, val_loss = evaluate_split(predict, state.params, val_split,
                                                       t.eval_batch_size, len(names), mesh)
      own = (metrics.scores(val_y, np.argmax(val_streams.logits(stream_fn, state.params,
                                                                max_range_m, mesh), -1), len(names))
             if fed_back else dict(accuracy=val_acc, macro_f1=val_f1))
      last = {"epoch": epoch, "step": step, "train/loss": loss, "train/accuracy": acc,
              "val/loss": val_loss, "val/accuracy": val_acc, "val/macro_f1": val_f1,
              "val/own_accuracy": own["accuracy"], "val/own_macro_f1": own["macro_f1"],
              "train/steps_per_s": batches.shape[0] / max(train_s, 1e-9),
              "time/epoch_s": time.time() - t0}
      with metrics_path.open("a") as f:
        f.write(json.dumps(last) + "\n")
      if progress:
        tqdm.write(f"epoch {epoch:3d}  step {step:6d}  train/loss {loss:.4f}  "
                   f"train/accuracy {acc:.3f}  val/accuracy {val_acc:.3f}  "
                   f"val/macro_f1 {val_f1:.3f}  "
                   + (f"(fed its own: {own['macro_f1']:.3f})  " if fed_back else "")
                   + f"({last['train/steps_per_s']:.1f} steps/s)")
      score = val_f1 if math.isfinite(val_f1) else -math.inf
      if score > best_f1 or meta.get("best") is None:
        best_f1 = score
        meta = dict(meta, best_epoch=epoch, best=last)
        ckpt.save_best(state.params, dict(epoch=epoch, step=step, metrics=last))
      meta = dict(meta, epoch=epoch, step=step)
      if epoch % t.checkpoint_every_epochs == 0 or epoch == t.epochs:
        ckpt.save_latest(state, meta)
        saved_step = step
  finally:
    ckpt.close()
  return dict(epoch=max(start, t.epochs), step=step, final=last, best=meta.get("best"),
              state=state)
