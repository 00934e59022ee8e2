"""Orbax checkpoints of a workdir, and `load_model` to rebuild the network from the workdir alone.

Layout of DIR/checkpoints/:
  config.json          the full config of the run (model.num_actions set from the dataset)
  action_names.json    label id -> action name, in order
  latest/<step>/       params + optimizer state, step, rng + meta (epoch, best so far): resume;
                       the two newest are kept, so a damaged one has one to fall back to
  best/<step>/         params + meta of the epoch with the highest val/macro_f1
  */<step>/files.sha256.json   the sha256 of every file of the step, written once Orbax has
                       finished it: a checkpoint is verified against it before it is used

In a job of several processes (`jaxnav.distributed`) every process saves and restores each
checkpoint together, as Orbax does it for several processes: each writes the shards of its
own devices' arrays (replicated ones once), process 0 writes the rest (metadata, the meta
JSON) and renames the finished step into place; a restore gives each process its devices'
part of the arrays shaped like the target it passes. Process 0 writes files.sha256.json and
the run files and says what it resumes from.
"""

from __future__ import annotations

import json
import pathlib
import sys

import jax
import ml_collections
import orbax.checkpoint as ocp

from jaxnav import distributed, files, schema
from jaxnav import models
from jaxnav.errors import CheckpointError, ConfigError
from jaxnav.files import atomic_write, read_json_text
from jaxnav.training import config as train_config
from jaxnav.training import state as tstate

WHICH = ("latest", "best")
CONFIG_FILE = "config.json"
ACTIONS_FILE = "action_names.json"
DIGESTS = "files.sha256.json"
AVERAGE = "average"   # the latest checkpoint's parameters' average (train.average_decay)
KEEP_LATEST = 2       # a damaged latest checkpoint leaves the one before to resume from
# Fields that may change when a run is resumed: they do not change what is computed.
RESUMABLE_FIELDS = ("train.epochs", "train.eval_batch_size", "train.device_data_max_mb",
                    "train.prefetch_batches", "train.checkpoint_every_epochs",
                    "train.data_parallel")   # how the step is spread, not what it computes
RESUMABLE_SECTIONS = ("dagger.",)   # what happens after training, not what it computes
UNVERIFIED = (f"it has no {DIGESTS} (its save was cut short by a kill, or a jaxnav from "
              "before checkpoints were verified wrote it)")
_RETRAIN = "delete the folder '{}' and rerun the training"
_RESTART = ("delete the folder '{}' and rerun the same `python -m jaxnav.train` command: the "
            "run starts again from epoch 1")


def ckpt_dir(workdir) -> pathlib.Path:
  return pathlib.Path(workdir).absolute() / "checkpoints"


def _manager(path: pathlib.Path, keep: int | None = 1,
             writer: bool = False) -> ocp.CheckpointManager:
  """Orbax's manager of a checkpoint folder; a writer (one run, under the workdir's lock) also
  clears the temporary folders of a save cut short."""
  return ocp.CheckpointManager(path, options=ocp.CheckpointManagerOptions(
      max_to_keep=keep, create=True, enable_async_checkpointing=False,
      cleanup_tmp_directories=writer))


def _step_dir(mngr: ocp.CheckpointManager, step: int) -> pathlib.Path:
  return pathlib.Path(mngr.directory) / str(step)


def _first_line(e: BaseException) -> str:
  """An exception's message in one line (without TensorStore's spec dump)."""
  text = str(e).strip().split(" See full TensorStore details")[0]
  return text.splitlines()[0][:300] if text else type(e).__name__


def write_digests(step_dir: pathlib.Path) -> None:
  """files.sha256.json of a finished checkpoint directory: the sha256 of each of its files."""
  files.write_json(step_dir / DIGESTS, files.folder_digests(step_dir, skip={DIGESTS}))


def damage(step_dir: pathlib.Path) -> str | None:
  """What is wrong with a checkpoint directory: None when every file its files.sha256.json
  names is there with that sha256, `UNVERIFIED` when it has none, else the first file missing,
  cut short or changed."""
  path = step_dir / DIGESTS
  if not path.is_file():
    return UNVERIFIED
  try:
    want = json.loads(path.read_bytes().decode())
    if not isinstance(want, dict):
      raise ValueError("not a table of files")
  except ValueError as e:          # JSONDecodeError, UnicodeDecodeError
    return f"'{path}' is damaged ({_first_line(e)})"
  for rel, digest in want.items():
    f = step_dir / rel
    if not f.is_file():
      return f"'{f}' is missing"
    if files.sha256(f) != digest:
      return f"'{f}' differs from the sha256 written with it in {DIGESTS} (cut short or changed)"
  return None


def _steps(path: pathlib.Path) -> list[int]:
  """The step directories of a checkpoint folder, newest first."""
  if not path.is_dir():
    return []
  return sorted((int(p.name) for p in path.iterdir() if p.name.isdigit() and p.is_dir()),
                reverse=True)


def good_steps(workdir, which: str) -> list[int]:
  """The steps of checkpoint `which` whose files all match their files.sha256.json, newest first."""
  path = ckpt_dir(workdir) / which
  return [s for s in _steps(path) if damage(path / str(s)) is None]


def _restore(mngr: ocp.CheckpointManager, step: int, args, fix=lambda: ""):
  """mngr.restore(step); any exception out of Orbax (a damaged checkpoint cut short, garbage
  bytes, files missing: TensorStore raises a bare Exception) is a CheckpointError naming its
  directory and fix(), not Orbax's traceback."""
  try:
    return mngr.restore(step, args=args)
  except Exception as e:   # pylint: disable=broad-except
    advice = fix()
    raise CheckpointError(f"checkpoint '{_step_dir(mngr, step)}' cannot be read "
                          f"({_first_line(e)})" + (f"; {advice}" if advice else "")) from e


def _previous_good(workdir, which: str, bad: int) -> str:
  """The advice after checkpoint `which`/`bad` failed its check: the previous good checkpoint
  (an older one of the same kind, else the other kind), named, and how to use it."""
  d = ckpt_dir(workdir)
  older = [s for s in good_steps(workdir, which) if s < bad]
  if older:
    good = d / which / str(older[0])
    use = (f"delete '{d / which / str(bad)}' and rerun: '{which}' is then that one"
           + (" (and `python -m jaxnav.train` resumes from it)" if which == "latest" else ""))
    return f"the previous good checkpoint is '{good}' (verified): {use}"
  other = "best" if which == "latest" else "latest"
  theirs = good_steps(workdir, other)
  if theirs:
    redo = (_RESTART if which == "latest" else _RETRAIN).format(d / which if which == "latest"
                                                                 else d)
    return (f"the previous good checkpoint is '{d / other / str(theirs[0])}' (the '{other}' one, "
            f"verified): pass --which={other} to use it; or, to make a new '{which}', {redo}")
  return f"no intact checkpoint is left in '{d}': {_RETRAIN.format(d)}"


_noted: set[pathlib.Path] = set()   # unverified checkpoints this process said it uses


def _open(workdir, which: str):
  """(manager, step) of the newest checkpoint `which` of workdir, verified (one without
  files.sha256.json is used as Orbax wrote it, saying so); (None, None) when there is none.
  CheckpointError naming the damage and the previous good checkpoint when it is damaged."""
  path = ckpt_dir(workdir) / which
  mngr = _manager(path, keep=None) if path.is_dir() else None
  step = mngr.latest_step() if mngr else None
  if step is None:
    if mngr:
      mngr.close()
    return None, None
  d = _step_dir(mngr, step)
  what = damage(d)
  if what == UNVERIFIED:
    if d not in _noted:              # said once per process, used every time
      _noted.add(d)
      if distributed.is_writer():
        print(f"note: checkpoint '{d}' is used unverified: {what}", file=sys.stderr)
  elif what is not None:
    mngr.close()
    raise CheckpointError(f"checkpoint '{d}' is damaged: {what}; "
                          + _previous_good(workdir, which, step))
  return mngr, step


def _run_file(path: pathlib.Path, fix: str) -> str:
  """The text of a JSON file beside the checkpoints; CheckpointError naming it and `fix` when
  it is missing or damaged."""
  return read_json_text(path, fix, CheckpointError)


def _saved_config(path: pathlib.Path, d: pathlib.Path) -> ml_collections.ConfigDict:
  """The run's config file, migrated; CheckpointError naming the file and every field it lacks
  or holds wrongly in the sections a training run reads (a file edited or damaged at its own
  layout version), where reading it would fail later on one of them."""
  cfg = schema.load(_run_file(path, _config_fix(d)), f"'{path}'")
  try:
    schema.validate(cfg, train_config.SECTIONS, checks=())
  except ConfigError as e:
    raise CheckpointError(f"'{path}' is not a config this jaxnav can run: {e}; "
                          f"{_config_fix(d)}") from None
  return cfg


def _config_fix(d: pathlib.Path) -> str:
  return (f"it names the config the run was trained with, so the run cannot be resumed or "
          f"loaded: delete '{d}' to train again from the start, or use a new --workdir")


def write_run_files(workdir, cfg, action_names: list[str]) -> None:
  """The config and action names beside the checkpoints; refuses a workdir of another run (one
  with no checkpoint yet, such as a run that failed before its first epoch, is not one).
  Checked and written by process 0 in a job of several processes; every process refuses."""
  distributed.first(f"the run files of '{workdir}'",
                    lambda: _write_run_files(workdir, cfg, action_names))


def _write_run_files(workdir, cfg, action_names: list[str]) -> None:
  d = ckpt_dir(workdir)
  d.mkdir(parents=True, exist_ok=True)
  path = d / CONFIG_FILE
  if path.is_file():
    old = _saved_config(path, d)
    diff = [f for f in schema.differences(old, cfg)
            if f not in RESUMABLE_FIELDS and not f.startswith(RESUMABLE_SECTIONS)]
    if diff and not any(_steps(d / which) for which in WHICH):
      print(f"note: '{workdir}' holds no checkpoint of the config in '{path}' "
            f"({', '.join(diff[:4])}{' ...' if len(diff) > 4 else ''} differ): that file is "
            "replaced by this run's config", file=sys.stderr)
    elif diff:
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
  return (_saved_config(d / CONFIG_FILE, d),
          json.loads(_run_file(d / ACTIONS_FILE, (
              f"rerun `python -m jaxnav.train` with the run's config and --workdir={workdir}: "
              "it writes the file again"))))


class Checkpointer:
  """The latest (full state, for resuming) and best-by-val-F1 (params) checkpoints of a run,
  each with its files.sha256.json, checked before a checkpoint is restored."""

  def __init__(self, workdir):
    d = ckpt_dir(workdir)
    self.latest = _manager(d / "latest", keep=KEEP_LATEST, writer=True)
    # Best checkpoints are pruned by hand (`_prune_best`): a best newer than the latest one
    # is dropped on resume, so the best before it must outlive it until latest catches up.
    self.best = _manager(d / "best", keep=None, writer=True)

  def _save(self, mngr: ocp.CheckpointManager, step: int, args) -> None:
    """Saves a step and then its files.sha256.json. An error out of Orbax is a CheckpointError
    naming the step (an OSError, such as a full disk, stays one); the step has no digests then,
    so a resume does not trust it over an older one."""
    try:
      mngr.save(step, args=args)
      mngr.wait_until_finished()
    except (OSError, CheckpointError):
      raise
    except Exception as e:   # pylint: disable=broad-except
      raise CheckpointError(f"checkpoint '{_step_dir(mngr, step)}' could not be written "
                            f"({_first_line(e)}); if the disk is full, free some space and "
                            "rerun the same command: it resumes from the last whole "
                            "checkpoint") from e
    if distributed.is_writer():
      write_digests(_step_dir(mngr, step))
    distributed.barrier(f"the digests of '{_step_dir(mngr, step)}'")

  def save_latest(self, state: tstate.TrainState, meta: dict) -> None:
    step = int(meta["step"])
    train = dict(opt_state=state.opt_state, step=state.step, rng=state.rng)
    evaluated = tstate.evaluated_params(state)   # the average, where the run keeps one
    more = {} if evaluated is state.params else {AVERAGE: ocp.args.StandardSave(evaluated)}
    self._save(self.latest, step, ocp.args.Composite(
        params=ocp.args.StandardSave(state.params), train=ocp.args.StandardSave(train),
        meta=ocp.args.JsonSave(meta), **more))
    self._prune_best(min(self.latest.all_steps()))

  def _prune_best(self, upto: int) -> None:
    """Keeps the newest best checkpoint at or before step `upto` (the oldest latest one: the
    best a resume from any latest checkpoint knows) and any newer one; deletes the rest."""
    for s in sorted(s for s in self.best.all_steps() if s <= upto)[:-1]:
      self.best.delete(s)

  def save_best(self, params, meta: dict) -> None:
    step = int(meta["step"])
    if step in self.best.all_steps():   # the same epoch redone after a resume
      self.best.delete(step)
    self._save(self.best, step, ocp.args.Composite(
        params=ocp.args.StandardSave(params), meta=ocp.args.JsonSave(meta)))

  def restore_latest(self, fresh: tstate.TrainState):
    """(state, meta) of the newest intact latest checkpoint shaped (and sharded) like
    `fresh`, or None when there is none.

    Each is verified first (`damage`); one without files.sha256.json is only used when no
    verified one is left (a run of a jaxnav from before). Newer damaged ones are named on
    stderr and removed: their epochs are trained again. CheckpointError naming them all when
    none is intact.
    """
    steps = sorted(self.latest.all_steps(), reverse=True)
    if not steps:
      return None
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, fresh)
    train = dict(opt_state=abstract.opt_state, step=abstract.step, rng=abstract.rng)
    args = ocp.args.Composite(params=ocp.args.StandardRestore(abstract.params),
                              train=ocp.args.StandardRestore(train), meta=ocp.args.JsonRestore())
    what = {s: damage(_step_dir(self.latest, s)) for s in steps}
    problems = {s: f"checkpoint '{_step_dir(self.latest, s)}' is damaged: {w}"
                for s, w in what.items() if w is not None}
    out = None
    for step in [s for s in steps if what[s] is None] + [s for s in steps if what[s] == UNVERIFIED]:
      try:
        out = _restore(self.latest, step, args)
        break
      except CheckpointError as e:
        problems[step] = str(e)
    latest_dir = pathlib.Path(self.latest.directory)
    if out is None:
      raise CheckpointError(f"no intact checkpoint to resume from: {'; '.join(problems.values())}; "
                            + _RESTART.format(latest_dir))
    here = f"'{_step_dir(self.latest, step)}' (epoch {out['meta']['epoch']})"
    newer = [s for s in steps if s > step]
    say = distributed.is_writer()
    if newer:
      distributed.barrier(f"the checkpoints of '{latest_dir}' checked")   # before any is deleted
    if newer and say:
      print(f"{'; '.join(problems[s] for s in newer)}; resuming from the newest intact checkpoint, "
            f"{here}: {'that one is' if len(newer) == 1 else 'those are'} removed and the epochs "
            "after it are trained again", file=sys.stderr)
    for s in newer:
      self.latest.delete(s)
    if what[step] == UNVERIFIED and say:
      print(f"note: resuming from {here}, unverified: {UNVERIFIED}", file=sys.stderr)
    t = out["train"]
    return (tstate.TrainState(params=out["params"], opt_state=t["opt_state"], step=t["step"],
                              rng=t["rng"]), out["meta"])

  def last_good(self) -> pathlib.Path | None:
    """The newest latest checkpoint whose files match their files.sha256.json, or None."""
    for s in sorted(self.latest.all_steps(), reverse=True):
      if damage(_step_dir(self.latest, s)) is None:
        return _step_dir(self.latest, s)
    return None

  def drop_best_after(self, step: int) -> None:
    """Forgets a best checkpoint newer than the resumed one (its epoch is redone identically)."""
    for s in self.best.all_steps():
      if s > step:
        self.best.delete(s)

  def close(self) -> None:
    self.latest.close()
    self.best.close()


def load_model(workdir, which: str = "best"):
  """Rebuilds the trained network of a workdir from its checkpoint, verified first.

  Args:
    workdir: a directory written by `python -m jaxnav.train`.
    which: 'best' (highest val/macro_f1) or 'latest'; of a run with `train.average_decay`,
      the parameters' average either way (what it scores and flies).

  Returns:
    (model, params, cfg, action_names): a `DroneActionNet`, its float32 params pytree (call
    `model.apply({'params': params}, depth (B,T,H,W,1) in [0,1], victim (B,T,4) m)`), the
    run's full ConfigDict (cfg.train.seq_len = T, cfg.camera.max_range_m for
    `normalize_depth`) and the action names indexed by label id. A damaged checkpoint is a
    CheckpointError naming the file and the previous good checkpoint.
  """
  if which not in WHICH:
    raise ValueError(f"which must be one of {WHICH}, got {which!r}")
  cfg, names = read_run_files(workdir)
  model = models.build_model(cfg.model)
  mngr, step = _open(workdir, which)
  if step is None:
    raise CheckpointError(f"'{workdir}' has no '{which}' checkpoint yet (no finished epoch)")
  # whole on this process's first device, however many devices and processes saved it
  here = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
  abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=here),
                          tstate.abstract_params(model, cfg.train.seq_len, cfg.camera.height,
                                                 cfg.camera.width))
  item = AVERAGE if which == "latest" and cfg.train.average_decay > 0 else "params"
  try:
    out = _restore(mngr, step, ocp.args.Composite(**{item: ocp.args.StandardRestore(abstract)}),
                   lambda: _previous_good(workdir, which, step))
  finally:
    mngr.close()
  return model, out[item], cfg, names


def load_meta(workdir, which: str = "best") -> dict | None:
  """The meta (epoch, step, metrics) of a workdir's checkpoint (verified first), or None."""
  mngr, step = _open(workdir, which)
  if step is None:
    return None
  try:
    return _restore(mngr, step, ocp.args.Composite(meta=ocp.args.JsonRestore()),
                    lambda: _previous_good(workdir, which, step))["meta"]
  finally:
    mngr.close()
