"""Orbax checkpoints of a workdir, and `load_model` to rebuild the network from the workdir alone.

Layout of DIR/checkpoints/:
  config.json          the full config of the run (model.num_actions set from the dataset)
  action_names.json    label id -> action name, in order
  latest/<step>/       params + optimizer state, step, rng + meta (epoch, best so far): resume
  best/<step>/         params + meta of the epoch with the highest val/macro_f1
"""

from __future__ import annotations

import json
import pathlib

import jax
import ml_collections
import orbax.checkpoint as ocp

from jaxnav import schema
from jaxnav import models
from jaxnav.errors import CheckpointError
from jaxnav.files import atomic_write, read_json_text
from jaxnav.training import state as tstate

WHICH = ("latest", "best")
CONFIG_FILE = "config.json"
ACTIONS_FILE = "action_names.json"
# Fields that may change when a run is resumed: they do not change what is computed.
RESUMABLE_FIELDS = ("train.epochs", "train.eval_batch_size", "train.device_data_max_mb",
                    "train.prefetch_batches", "train.checkpoint_every_epochs",
                    "train.data_parallel")   # how the step is spread, not what it computes
RESUMABLE_SECTIONS = ("dagger.",)   # what happens after training, not what it computes


# How to mend a damaged checkpoint. `latest` keeps one step, so without it the run starts
# over; `best` is only written when an epoch improves, so a resume would not redo it.
_REDO = dict(latest="delete that directory and rerun the same `python -m jaxnav.train` command: "
                    "the run starts again from epoch 1",
             best="delete that directory and use the 'latest' checkpoint, or delete the "
                  "workdir's checkpoints/ folder and rerun the training")


def ckpt_dir(workdir) -> pathlib.Path:
  return pathlib.Path(workdir).absolute() / "checkpoints"


def _manager(path: pathlib.Path, keep: int | None = 1) -> ocp.CheckpointManager:
  return ocp.CheckpointManager(path, options=ocp.CheckpointManagerOptions(
      max_to_keep=keep, create=True, enable_async_checkpointing=False))


def _restore(mngr: ocp.CheckpointManager, step: int, args, fix: str):
  """mngr.restore(step); a damaged checkpoint (cut short, garbage bytes, files missing) is a
  CheckpointError naming its directory and `fix`, not Orbax's or TensorStore's traceback."""
  try:
    return mngr.restore(step, args=args)
  except (ValueError, KeyError, OSError) as e:   # json, tensorstore, a missing item
    msg = str(e).strip().splitlines()[0][:300] if str(e).strip() else type(e).__name__
    raise CheckpointError(f"checkpoint '{mngr.directory / str(step)}' cannot be read ({msg}); "
                          f"{fix}") from e


def _run_file(path: pathlib.Path, fix: str) -> str:
  """The text of a JSON file beside the checkpoints; CheckpointError naming it and `fix` when
  it is missing or damaged."""
  return read_json_text(path, fix, CheckpointError)


def _config_fix(d: pathlib.Path) -> str:
  return (f"it names the config the run was trained with, so the run cannot be resumed or "
          f"loaded: delete '{d}' to train again from the start, or use a new --workdir")


def write_run_files(workdir, cfg, action_names: list[str]) -> None:
  """The config and action names beside the checkpoints; refuses a workdir of another run."""
  d = ckpt_dir(workdir)
  d.mkdir(parents=True, exist_ok=True)
  path = d / CONFIG_FILE
  if path.is_file():
    old = schema.load(_run_file(path, _config_fix(d)), f"'{path}'")
    diff = [f for f in schema.differences(old, cfg)
            if f not in RESUMABLE_FIELDS and not f.startswith(RESUMABLE_SECTIONS)]
    if diff:
      raise CheckpointError(
          f"'{workdir}' holds a training run with a different config ({', '.join(diff[:8])}"
          f"{' ...' if len(diff) > 8 else ''} differ); refusing to mix them. Use a new --workdir, "
          "or pass the same overrides as that run.")
  atomic_write(path, schema.dump(cfg).encode())    # a kill leaves the old file or the new
  atomic_write(d / ACTIONS_FILE, json.dumps(list(action_names)).encode())


def read_run_files(workdir) -> tuple[ml_collections.ConfigDict, list[str]]:
  d = ckpt_dir(workdir)
  if not (d / CONFIG_FILE).is_file():
    raise CheckpointError(f"'{workdir}' has no trained model ({d / CONFIG_FILE} missing); train "
                          f"one with `python -m jaxnav.train --config=configs/default.py "
                          f"--workdir={workdir}`")
  return (schema.load(_run_file(d / CONFIG_FILE, _config_fix(d)), f"'{d / CONFIG_FILE}'"),
          json.loads(_run_file(d / ACTIONS_FILE, (
              f"rerun `python -m jaxnav.train` with the run's config and --workdir={workdir}: "
              "it writes the file again"))))


class Checkpointer:
  """The latest (full state, for resuming) and best-by-val-F1 (params) checkpoints of a run."""

  def __init__(self, workdir):
    d = ckpt_dir(workdir)
    self.latest = _manager(d / "latest")
    # Best checkpoints are pruned by hand (`_prune_best`): a best newer than the latest one
    # is dropped on resume, so the best before it must outlive it until latest catches up.
    self.best = _manager(d / "best", keep=None)

  def save_latest(self, state: tstate.TrainState, meta: dict) -> None:
    step = int(meta["step"])
    train = dict(opt_state=state.opt_state, step=state.step, rng=state.rng)
    self.latest.save(step, args=ocp.args.Composite(
        params=ocp.args.StandardSave(state.params), train=ocp.args.StandardSave(train),
        meta=ocp.args.JsonSave(meta)))
    self.latest.wait_until_finished()
    self._prune_best(step)

  def _prune_best(self, upto: int) -> None:
    """Keeps the newest best checkpoint at or before step `upto` (the one a resume from
    there knows) and any newer one; deletes the rest."""
    for s in sorted(s for s in self.best.all_steps() if s <= upto)[:-1]:
      self.best.delete(s)

  def save_best(self, params, meta: dict) -> None:
    step = int(meta["step"])
    if step in self.best.all_steps():   # the same epoch redone after a resume
      self.best.delete(step)
    self.best.save(step, args=ocp.args.Composite(
        params=ocp.args.StandardSave(params), meta=ocp.args.JsonSave(meta)))
    self.best.wait_until_finished()

  def restore_latest(self, fresh: tstate.TrainState):
    """(state, meta) of the latest checkpoint shaped like `fresh`, or None when there is none."""
    step = self.latest.latest_step()
    if step is None:
      return None
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, fresh)
    train = dict(opt_state=abstract.opt_state, step=abstract.step, rng=abstract.rng)
    out = _restore(self.latest, step, ocp.args.Composite(
        params=ocp.args.StandardRestore(abstract.params), train=ocp.args.StandardRestore(train),
        meta=ocp.args.JsonRestore()), _REDO["latest"])
    t = out["train"]
    return (tstate.TrainState(params=out["params"], opt_state=t["opt_state"], step=t["step"],
                              rng=t["rng"]), out["meta"])

  def drop_best_after(self, step: int) -> None:
    """Forgets a best checkpoint newer than the resumed one (its epoch is redone identically)."""
    for s in self.best.all_steps():
      if s > step:
        self.best.delete(s)

  def close(self) -> None:
    self.latest.close()
    self.best.close()


def load_model(workdir, which: str = "best"):
  """Rebuilds the trained network of a workdir.

  Args:
    workdir: a directory written by `python -m jaxnav.train`.
    which: 'best' (highest val/macro_f1) or 'latest'.

  Returns:
    (model, params, cfg, action_names): a `DroneActionNet`, its float32 params pytree (call
    `model.apply({'params': params}, depth (B,T,H,W,1) in [0,1], victim (B,T,4) m)`), the
    run's full ConfigDict (cfg.train.seq_len = T, cfg.camera.max_range_m for
    `normalize_depth`) and the action names indexed by label id.
  """
  if which not in WHICH:
    raise ValueError(f"which must be one of {WHICH}, got {which!r}")
  cfg, names = read_run_files(workdir)
  model = models.build_model(cfg.model)
  path = ckpt_dir(workdir) / which
  mngr = _manager(path) if path.is_dir() else None
  step = mngr.latest_step() if mngr else None
  if step is None:
    raise CheckpointError(f"'{workdir}' has no '{which}' checkpoint yet (no finished epoch)")
  abstract = tstate.abstract_params(model, cfg.train.seq_len, cfg.camera.height, cfg.camera.width)
  out = _restore(mngr, step, ocp.args.Composite(params=ocp.args.StandardRestore(abstract)),
                 _REDO[which])
  mngr.close()
  return model, out["params"], cfg, names


def load_meta(workdir, which: str = "best") -> dict | None:
  """The meta (epoch, step, metrics) of a workdir's checkpoint, or None."""
  path = ckpt_dir(workdir) / which
  if not path.is_dir():
    return None
  mngr = _manager(path)
  step = mngr.latest_step()
  meta = None
  if step is not None:
    meta = _restore(mngr, step, ocp.args.Composite(meta=ocp.args.JsonRestore()),
                    _REDO[which])["meta"]
  mngr.close()
  return meta

