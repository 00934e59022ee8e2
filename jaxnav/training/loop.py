"""The training loop: setup (dataset, windows, model, state, step, checkpoints), then epochs
with periodic actions.

`train` builds a `Run` once, then every epoch runs the jitted steps and hands the epoch's
record to its hooks, in order: `ValScores` (windowed val accuracy, macro-F1, loss),
`FedBackScores` (val scored with the model's own predictions as the action flown last, for
a model that takes that input), `LogMetrics` (a line of metrics.jsonl and of the console),
`KeepBest` (the best checkpoint by val macro-F1) and `SaveLatest` (the resumable checkpoint
every `train.checkpoint_every_epochs`). A caller can pass its own hooks after these.

In a job of several processes (`jaxnav.distributed`) every process runs all of it on the
mesh over every process's devices, each feeding only its own devices; process 0 holds the
workdir's lock and writes metrics.jsonl, train_info.json and the run files; the checkpoints
are saved and restored by all of them together (`checkpoint`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import pathlib
import time
from typing import Any, Callable

import numpy as np
from tqdm import tqdm

from jaxnav import distributed, files, models
from jaxnav.data import dataset
from jaxnav.errors import ConfigError, TrainingDiverged
from jaxnav.models import streaming
from jaxnav.sim.config import action_table
from jaxnav.training import checkpoint, fed_back, labels, metrics, parallel, windows
from jaxnav.training import history as history_
from jaxnav.training import splits as splits_
from jaxnav.training import state as tstate
from jaxnav.training import step as step_
from jaxnav.training.config import validate
from jaxnav.training.history import METRICS_FILE

INFO_FILE = "train_info.json"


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


@dataclasses.dataclass
class Run:
  """What the epoch loop and its hooks share: built once by `setup`, the state updated as it goes."""
  cfg: Any                      # the run's config (model.num_actions and depth_max_m from the data)
  workdir: pathlib.Path
  names: list[str]              # action names in label order
  train_split: windows.Split
  val_split: windows.Split
  model: models.DroneActionNet
  state: tstate.TrainState
  step_fn: Callable
  predict: Callable
  ckpt: checkpoint.Checkpointer
  mesh: Any
  meta: dict                    # epoch, step, best_epoch, best (what the latest checkpoint keeps)
  history: list[dict]           # the epochs logged so far
  progress: bool = True
  step: int = 0                 # optimizer steps taken
  saved_step: int = 0           # the step of the latest checkpoint
  release: Callable = lambda: None   # gives the workdir's lock back (`train` calls it at the end)

  @property
  def start_epoch(self) -> int:
    return int(self.meta["epoch"])


def setup(cfg, workdir, progress: bool = True, extra_train=(), init_params=None) -> Run:
  """Everything the epochs need: the dataset (generated when missing), its windows on the
  devices, the model and its state (restored from the latest checkpoint, or train.seed's, or
  init_params), the jitted step and prediction, and the run files beside the checkpoints."""
  validate(cfg)
  mesh = parallel.data_mesh(cfg.train.data_parallel)
  parallel.check_batch_sizes(cfg.train, parallel.num_devices(mesh))
  workdir = pathlib.Path(workdir)
  with contextlib.ExitStack() as held:
    # one command writes a workdir at a time: the lock is held until the run's `release`
    held.enter_context(files.workdir_lock(workdir))
    run = _prepare(cfg, workdir, mesh, progress, extra_train, init_params)
    run.release = held.pop_all().close
  return run


def _prepare(cfg, workdir: pathlib.Path, mesh, progress: bool, extra_train, init_params) -> Run:
  data_dir = splits_.prepare_dataset(cfg, workdir, progress)
  man = dataset.manifest(data_dir)
  names = list(man["action_names"])
  cfg = splits_.with_dataset(cfg, man)
  checkpoint.write_run_files(workdir, cfg, names)
  t = cfg.train

  splits = splits_.load_splits(cfg, data_dir, names, extra_train=extra_train, mesh=mesh,
                               progress=progress)
  train_split, val_split = splits["train"], splits["val"]
  for name, s in splits.items():
    if s.num_windows == 0:
      raise ConfigError(f"the {name} split has no {t.seq_len}-frame windows; lower train.seq_len")
  train_labels = train_split.labels[train_split.ends]
  info = run_info(cfg, names, train_split, val_split, labels.class_weights(train_labels, len(names)))

  model = models.build_model(cfg.model)
  tx = tstate.make_optimizer(t.learning_rate, t.lr_schedule,
                             t.epochs * windows.steps_per_epoch(train_split, t.batch_size,
                                                                t.steps_per_epoch),
                             t.average_decay)
  state = tstate.create_train_state(model, tx, t.seq_len, cfg.camera.height, cfg.camera.width,
                                    t.seed)
  if init_params is not None:
    state = state.replace(params=init_params, opt_state=tx.init(init_params))
  info.update(num_params=models.count_params(state.params),
              extra_train=[str(d) for d in extra_train], devices=parallel.num_devices(mesh))
  files.write_json(workdir / INFO_FILE, info, sort_keys=False)
  ckpt = checkpoint.Checkpointer(workdir)
  state = parallel.replicate(state, mesh)     # restored as it is laid out on the mesh
  restored = ckpt.restore_latest(state)
  meta = dict(epoch=0, step=0, best_epoch=0, best=None)
  if restored is not None:
    state, meta = restored
  ckpt.drop_best_after(int(meta["step"]))
  start = int(meta["epoch"])
  metrics_path = workdir / METRICS_FILE
  history = [m for m in history_.read_metrics(metrics_path) if m["epoch"] <= start]
  # atomic: a kill while it is rewritten must not lose the epochs already logged
  files.atomic_write(metrics_path, "".join(json.dumps(m) + "\n" for m in history).encode())
  if progress:
    print(f"{info['num_params']:,} parameters; {train_split.num_windows} train / "
          f"{val_split.num_windows} val windows of {t.seq_len} frames; "
          f"{'resuming after epoch ' + str(start) if start else 'from scratch'}"
          + (f"; data-parallel over {mesh.size} devices" if mesh is not None else ""))
    _print_histogram(info)

  hp = step_.StepConfig.of(t, train_labels, names, action_table(cfg.sim), cfg.sensor,
                           cfg.camera.max_range_m)
  step_fn = step_.make_train_step(model, tx, hp, indexed=train_split.on_device, mesh=mesh)
  predict = step_.make_predict(model, t.seq_len, indexed=val_split.on_device, mesh=mesh,
                               rules_prior=t.rules_prior)
  return Run(cfg=cfg, workdir=workdir, names=names, train_split=train_split, val_split=val_split,
             model=model, state=state, step_fn=step_fn, predict=predict, ckpt=ckpt, mesh=mesh,
             meta=meta, history=history, progress=progress, step=int(meta["step"]),
             saved_step=int(meta["step"]))


# ------------------------------------------------------------------------ hooks
# Each hook is called as hook(run, record) after every epoch, in order; it may add fields
# to the epoch's record (a dict of slash-namespaced metrics) or act on the run.


class ValScores:
  """val/loss, val/accuracy, val/macro_f1 of the windowed val split."""

  def __call__(self, run: Run, record: dict) -> None:
    _, _, acc, f1, loss = step_.evaluate_split(run.predict, tstate.evaluated_params(run.state),
                                              run.val_split, run.cfg.train.eval_batch_size,
                                              len(run.names), run.mesh)
    record.update({"val/loss": loss, "val/accuracy": acc, "val/macro_f1": f1})


class FedBackScores:
  """val/own_accuracy, val/own_macro_f1: the val episodes streamed with the model's own
  previous prediction as the action flown last, what a policy would have. A model without
  that input gets the windowed logits from the stream too (tested), so it copies val/*."""

  def __init__(self, run: Run):
    self.active = bool(run.model.spec.prev_action_embed_dim)
    if self.active:
      self.stream_fn = streaming.make_stream_fn(run.model, run.cfg.train.seq_len)
      self.streams = fed_back.EpisodeStreams(run.val_split)
      self.y = run.val_split.true_labels[run.val_split.ends]

  def __call__(self, run: Run, record: dict) -> None:
    if not self.active:
      record.update({"val/own_accuracy": record["val/accuracy"],
                     "val/own_macro_f1": record["val/macro_f1"]})
      return
    logits = self.streams.logits(self.stream_fn, tstate.evaluated_params(run.state), run.model,
                                 run.mesh)
    own = metrics.scores(self.y, np.argmax(logits, -1), len(run.names))
    record.update({"val/own_accuracy": own["accuracy"], "val/own_macro_f1": own["macro_f1"]})


class LogMetrics:
  """Appends the epoch's record to metrics.jsonl and prints it."""

  def __call__(self, run: Run, record: dict) -> None:
    record["time/epoch_s"] = time.time() - record.pop("_started")
    run.history.append(record)
    if distributed.is_writer():
      with (run.workdir / METRICS_FILE).open("a") as f:
        f.write(json.dumps(record) + "\n")
    if run.progress:
      own = record["val/own_macro_f1"]
      tqdm.write(f"epoch {record['epoch']:3d}  step {record['step']:6d}  "
                 f"train/loss {record['train/loss']:.4f}  train/accuracy {record['train/accuracy']:.3f}  "
                 f"val/accuracy {record['val/accuracy']:.3f}  val/macro_f1 {record['val/macro_f1']:.3f}  "
                 + (f"(fed its own: {own:.3f})  " if run.model.spec.prev_action_embed_dim else "")
                 + f"({record['train/steps_per_s']:.1f} steps/s)")


def _score(record: dict) -> float:
  f1 = record["val/macro_f1"]
  return f1 if math.isfinite(f1) else -math.inf


class KeepBest:
  """The best checkpoint (the evaluated params: the moving average where the run keeps one)
  of the epoch with the highest val/macro_f1 so far."""

  def __call__(self, run: Run, record: dict) -> None:
    best = run.meta.get("best")
    if best is None or _score(record) > _score(best):
      run.meta = dict(run.meta, best_epoch=record["epoch"], best=record)
      run.ckpt.save_best(tstate.evaluated_params(run.state),
                         dict(epoch=record["epoch"], step=record["step"], metrics=record))


class SaveLatest:
  """The resumable checkpoint (full state and meta) every train.checkpoint_every_epochs, and
  after the last epoch."""

  def __call__(self, run: Run, record: dict) -> None:
    epoch, t = record["epoch"], run.cfg.train
    run.meta = dict(run.meta, epoch=epoch, step=record["step"])
    if epoch % t.checkpoint_every_epochs == 0 or epoch == t.epochs:
      run.ckpt.save_latest(run.state, run.meta)
      run.saved_step = record["step"]


def default_hooks(run: Run) -> list:
  return [ValScores(), FedBackScores(run), LogMetrics(), KeepBest(), SaveLatest()]


# ------------------------------------------------------------------------ the loop


def train(cfg, workdir, progress: bool = True, extra_train=(), init_params=None,
          hooks=()) -> dict:
  """Trains (or resumes) the run of cfg in workdir.

  Args:
    cfg: a full jaxnav config (`jaxnav.config.defaults()` plus changes).
    workdir: DIR; the dataset is DIR/dataset (generated first when missing), metrics go to
      DIR/metrics.jsonl, checkpoints to DIR/checkpoints.
    progress: tqdm bars and printed summaries.
    extra_train: directories of more recorded frames (DAgger rounds) whose train split joins
      DIR/dataset's.
    init_params: parameters to start from instead of train.seed's initialisation (a warm
      start); ignored when the run resumes from its own checkpoint.
    hooks: more hook(run, record) callables, run after the default ones every epoch.

  Returns:
    {'epoch', 'step', 'final': last epoch's metrics, 'best': best epoch's metrics,
     'state': the final TrainState}.
  """
  run = setup(cfg, workdir, progress, extra_train, init_params)
  t = run.cfg.train
  try:
    every_epoch = default_hooks(run) + list(hooks)
    for epoch in range(run.start_epoch + 1, t.epochs + 1):
      batches = windows.epoch_batches(run.train_split, t.batch_size, epoch, t.seed,
                                      t.class_balance, t.steps_per_epoch)
      t0 = time.time()
      with tqdm(total=batches.shape[0], desc=f"epoch {epoch}/{t.epochs}", disable=not progress,
                leave=False, unit="step") as bar:
        try:
          run.state, loss, acc = train_epoch(run.step_fn, run.state, run.train_split, batches,
                                             run.step, bar, run.mesh)
        except TrainingDiverged as e:
          good = run.ckpt.last_good()     # named only once its files match their sha256
          kept = (f"The last good checkpoint, '{good}' (verified), is kept" if good else
                  f"No checkpoint of this run in {checkpoint.ckpt_dir(run.workdir)} is verified")
          raise TrainingDiverged(f"{e} (epoch {epoch}); stopping. {kept}") from None
      run.step += batches.shape[0]
      record = {"epoch": epoch, "step": run.step, "train/loss": loss, "train/accuracy": acc,
                "train/steps_per_s": batches.shape[0] / max(time.time() - t0, 1e-9),
                "_started": t0}
      for hook in every_epoch:
        hook(run, record)
  finally:
    run.ckpt.close()
    run.release()
  return dict(epoch=max(run.start_epoch, t.epochs), step=run.step,
              final=run.history[-1] if run.history else None, best=run.meta.get("best"),
              state=run.state)
