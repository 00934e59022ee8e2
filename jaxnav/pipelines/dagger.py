"""DAgger (Ross, Gordon and Bagnell, 2011): the trained model flies the training scenes, the
expert labels every state the model visits, and the model trains again on all the frames so far.

The dataset shows the model only states the expert's drone reached (with its executed-action
noise). Flying on its own, the model drifts into states the expert never was in, and there it
has seen no label (a model fed the action it flew last learns to keep flying it:
experiments/results.md, "Closed loop").
Each round records where the model actually goes, with the expert's choice from that exact
state as the label, so what it learns next is how to get back.

A round flies the dataset's train scenes again (`dagger.scenes = "train"`) or new ones
(`"fresh"`: ids in a range no dataset and no report's "unseen" flight holds,
`jaxnav.data.episodes.fresh_ids`), with the expert's label flown instead on a fraction
`dagger.expert_prob * dagger.expert_decay ** (r - 1)` of the steps. With `dagger.patience`
the rounds stop once that many in a row have not flown the val scenes better (the model alone,
or over the rules: `dagger.choose_by`).

Layout of DIR/dagger/ (DIR holds the trained run, round 0):
  round-01/data/       the model of round 0 flown over the round's scenes: shards + manifest
                       as a dataset's ('label' is the expert's action, 'executed' the model's)
  round-01/            a training run on DIR/dataset's train split + the data of rounds
                       1..r, started from the previous round's best parameters; its
                       `dataset` is a link to DIR/dataset (val and test are never flown here)
  round-01/fly/        its closed-loop flights over `dagger.fly_split` (`jaxnav.fly`'s output)
  rounds.json / rounds.md / rounds.png   one row per round: val scores and closed loop
  last -> round-NN     the last round's run, for `jaxnav.evaluate`, `fly`, `export`, `predict`
  best -> round-NN     with fly_split "val" or "tune": the round that flew best there (DIR
                       itself for round 0)

Every split is labelled by `train.teacher` when it is loaded (recordings too: with "rules",
the rule-based pilot relabels each recorded frame); `dagger.teacher` can give the rounds
another teacher than round 0's.

Every step is resumable: recorded batches are verified shards, the trainings resume from
their checkpoints, and a finished round is not redone (its run's trained.json: a finished
training needs only its best checkpoint).
"""

from __future__ import annotations

import json
import os
import pathlib

import jax
import ml_collections
import numpy as np

from jaxnav import distributed, schema
from jaxnav.data import dataset, episodes, recorder
from jaxnav.data import generate as gen
from jaxnav.errors import DataError
from jaxnav.evaluation import plots
from jaxnav import files
from jaxnav.files import atomic_write, read_json, write_json
from jaxnav.render.camera import Camera
from jaxnav.reporting import markdown_table, write_results
from jaxnav.rollout import closed_loop, policies
from jaxnav.pipelines.config import CHOOSE_BY, validate
from jaxnav.sim.env import Env
from jaxnav.training import checkpoint, loop, splits

FORMAT = "jaxnav-dagger-1"
TRAINED = "trained.json"   # in a round's run: its training finished, with what, and its best step


def round_dir(workdir, r: int) -> pathlib.Path:
  return pathlib.Path(workdir) / "dagger" / f"round-{r:02d}"


def round_config(cfg) -> ml_collections.ConfigDict:
  """The config of a round's training run: the base run's with `dagger.epochs` epochs, and
  `dagger.teacher`'s labels on all its frames where that is not "same"."""
  out = ml_collections.ConfigDict(cfg.to_dict())
  out.train.epochs = cfg.dagger.epochs
  out.train.steps_per_epoch = cfg.dagger.steps_per_epoch
  if cfg.dagger.teacher != "same":
    out.train.teacher = cfg.dagger.teacher
  return out


def flown_episodes(cfg, r: int = 1) -> np.ndarray:
  """The scenes round r flies: the first `dagger.episodes` of the train split (0: all), or
  as many fresh scenes of round r (`dagger.scenes = "fresh"`; 0: as many as the train split)."""
  ids = np.asarray(episodes.split_of_episodes(cfg.data.num_episodes, cfg.data.split_fractions)["train"])
  if cfg.dagger.scenes == "fresh":
    return episodes.fresh_ids(r, cfg.dagger.episodes or ids.size)
  return ids[:cfg.dagger.episodes] if cfg.dagger.episodes else ids


def expert_prob(cfg, r: int) -> float:
  """The fraction of round r's steps flown by the expert's label (DAgger's beta_r)."""
  return float(cfg.dagger.expert_prob * cfg.dagger.expert_decay ** (r - 1))


def _recording_config(cfg, r: int, policy_step: int) -> dict:
  """What a recording depends on: the scenes, how it is flown, and by which checkpoint: the
  best of round r - 1's run, at its step (more rounds or epochs, or another fly_split, leave
  the recordings made so far valid; so does a workdir moved or renamed)."""
  return dict(format=FORMAT, round=r, data=json.loads(gen.data_config_json(cfg)),
              dagger=dict(expert_prob=expert_prob(cfg, r), episodes=cfg.dagger.episodes,
                          scenes=cfg.dagger.scenes,
                          **({"over_rules": cfg.dagger.rules_prior}
                             if cfg.dagger.record_over_rules else {})),
              policy=dict(round=r - 1, step=policy_step))


def _named_by_round(seen, policy_dir: pathlib.Path, r: int):
  """A recording config written when the policy was named by its run's folder (which moving
  or renaming the workdir changes), in the form that names its round."""
  policy = seen.get("policy") if isinstance(seen, dict) else None
  if isinstance(policy, dict) and set(policy) == {"run", "step"} and policy["run"] == policy_dir.name:
    return dict(seen, policy=dict(round=r - 1, step=policy["step"]))
  return seen


def _same_recording(seen, want: dict, where: pathlib.Path) -> bool:
  """Whether a recording's saved config is `want`, its data part compared as a dataset's
  config is (`schema.same_saved`): a jaxnav whose config layout grew since leaves it valid."""
  if not (isinstance(seen, dict) and isinstance(seen.get("data"), dict)):
    return False
  rest = lambda rec: {k: v for k, v in rec.items() if k != "data"}
  return (rest(seen) == rest(want)
          and schema.same_saved(seen["data"], want["data"], f"'{where}'"))


def record_round(cfg, policy_dir: pathlib.Path, out: pathlib.Path, r: int,
                 progress: bool = True) -> dict:
  """Flies the best model of `policy_dir` (over the rules, with `dagger.record_over_rules`)
  over round r's scenes and stores every frame with the expert's label (resumes a killed
  recording; a finished one is returned as it is)."""
  model, params, run_cfg, _ = checkpoint.load_model(policy_dir)
  step = int(checkpoint.load_meta(policy_dir)["step"])
  want = _recording_config(cfg, r, step)

  def finished():   # on process 0 in a job of several processes; the others follow
    out.mkdir(parents=True, exist_ok=True)
    cfg_file = out / "config.json"
    if cfg_file.is_file():
      redo = f"delete the folder '{out}' (and the rounds after it) to record round {r} again"
      seen = read_json(cfg_file, f"it says what round {r} was recorded with: {redo}")
      if not _same_recording(_named_by_round(seen, policy_dir, r), want, cfg_file):
        raise DataError(f"'{out}' holds round {r} recorded with another config or model; "
                        f"refusing to mix them. To redo them, {redo}.")
      return gen.finished_manifest(out, progress) is not None   # damaged: rebuilt below
    if any(out.iterdir()):
      raise DataError(f"'{out}' is not empty and is not a DAgger recording; refusing to write there")
    write_json(cfg_file, want)
    return False

  if distributed.first(f"round {r}'s recording in '{out}'", finished):
    return dataset.manifest(out)

  env = Env(cfg)
  camera = gen.camera_of(env)
  prior = policies.rules_prior(cfg.dagger.rules_prior) if cfg.dagger.record_over_rules else None
  pilot = policies.learned_policy(model, params, run_cfg.train.seq_len, camera, prior)
  chunk = gen.chunk_length(cfg.data.steps_per_episode)

  def init(ids):
    models, states, keys = episodes.init_batch(env, cfg.seed, ids)
    keys = jax.vmap(lambda k: jax.random.fold_in(k, r))(keys)   # expert_prob draws per round
    return models, states, recorder.init_memories(env, models, states, pilot), keys

  ids = flown_episodes(cfg, r)
  shards, dropped = gen.record_batches(
      env, out, ids, {int(e): "train" for e in ids}, jax.jit(init),
      recorder.make_chunk_fn(env, camera, chunk, pilot, expert_prob(cfg, r)), chunk, progress,
      desc=f"dagger round {r}: flights")
  man = gen.manifest_of(cfg, env, out, shards, dict(train=ids.tolist(), val=[], test=[]),
                        dropped, pilot="model")
  man.update(format=FORMAT, round=r, policy=want["policy"],
             expert_agrees=_agreement(out, shards))
  write_json(out / dataset.MANIFEST, man)
  distributed.barrier(f"the manifest of '{out}'")     # written (by process 0) before it is read
  return man


def _agreement(out: pathlib.Path, shards) -> float:
  """Fraction of recorded frames where the model flew what the expert would have."""
  same = total = 0
  for s in shards:
    with np.load(out / s["file"], allow_pickle=False) as z:
      same += int((z["label"] == z["executed"]).sum())
      total += z["label"].size
  return same / max(total, 1)


def train_round(cfg, run_path: pathlib.Path, progress: bool = True, data_dirs=(),
                init_from: pathlib.Path | None = None) -> None:
  """Trains a round's run (round 0: the base run) on its dataset plus the recordings
  `data_dirs`, from the best parameters of `init_from` (or train.seed's), and writes its
  TRAINED record. A run whose record says it finished with these epochs and recordings, and
  whose best checkpoint is the one it ended with, is left as it is (its config still checked):
  its `latest` checkpoint is not needed again, so a run carried to another machine may leave
  it behind (`experiments/closed_loop/carry_state.py`)."""
  t = cfg.train
  want = dict(epochs=t.epochs, steps_per_epoch=t.steps_per_epoch,
              recordings=[d.parent.name for d in data_dirs])
  record = run_path / TRAINED
  if record.is_file():
    try:
      seen, man = read_json(record), dataset.manifest(run_path / "dataset")
    except DataError:       # cut short, or no dataset: trained (resumed) as any run
      seen = None
    if isinstance(seen, dict) and {k: seen.get(k) for k in want} == want:
      # refuses a workdir of another config, as training it would
      checkpoint.write_run_files(run_path, splits.with_dataset(cfg, man), man["action_names"])
      if (checkpoint.load_meta(run_path) or {}).get("step") == seen.get("best_step"):
        return
  params = None if init_from is None else checkpoint.load_model(init_from)[1]
  loop.train(cfg, run_path, progress, extra_train=list(data_dirs), init_params=params)
  if distributed.is_writer():
    write_json(record, dict(want, best_step=checkpoint.load_meta(run_path)["step"]))


def _row(r: int, run: pathlib.Path, train_frames: int, flown: dict | None,
         recorded: dict | None) -> dict:
  best = (checkpoint.load_meta(run) or {}).get("metrics", {})
  row = dict(round=r, train_frames=train_frames, val_accuracy=best.get("val/accuracy"),
             val_macro_f1=best.get("val/macro_f1"))
  if recorded is not None:
    row.update(recorded_frames=recorded["num_frames"],
               recorded_success=round(recorded["model"]["success_rate"], 3),
               expert_agrees=round(recorded["expert_agrees"], 3))
  if flown is not None:
    by = {x["pilot"]: x for x in flown["rows"]}
    row.update(fly_reached_first=by["model"]["reached_first"], fly_success=by["model"]["success"],
               rules_reached_first=by["rules"]["reached_first"],
               expert_reached_first=by["expert"]["reached_first"])
    if "model+rules" in by:
      row.update(over_rules_reached_first=by["model+rules"]["reached_first"],
                 over_rules_scenery=by["model+rules"]["scenery_collision"])
  return row


def run(cfg, workdir, progress: bool = True) -> list[dict]:
  """Trains the run of cfg in workdir if needed (round 0), then `dagger.rounds` rounds.

  Returns one row per round (val scores of its best checkpoint, what it recorded, and its
  closed-loop flights) and writes them to DIR/dagger/rounds.{json,md,png}.
  """
  validate(cfg)
  base = pathlib.Path(workdir)
  with files.workdir_lock(base):     # no other command writes DIR meanwhile (train re-enters it)
    return _rounds(cfg, base, progress)


def _rounds(cfg, base: pathlib.Path, progress: bool) -> list[dict]:
  d = cfg.dagger
  train_round(cfg, base, progress)
  split = d.fly_split

  ids = None if split == "none" else episodes.episode_ids(cfg, split).tolist()
  theirs = None   # the rule-based pilot's and the expert's flights, flown once
  flown_now = {}  # run -> its flights, where flown in this call (for the last round's video)

  def fly(run_path):
    nonlocal theirs
    if split == "none":
      return None
    saved = run_path / "fly" / f"{split}.json"
    if saved.is_file():   # this checkpoint flown before (a resumed run): not flown again
      try:
        report = read_json(saved)
      except DataError:   # cut short by a kill: flown again
        report = {}
      if (isinstance(report, dict) and report.get("which") == "best"
          and report.get("episode_ids") == ids
          and report.get("step") == checkpoint.load_meta(run_path)["step"]
          and report.get("rules_prior", 0.0) == d.rules_prior
          and report.get("veto_m") == (cfg.expert.backoff_m if d.veto else None)):
        return report
    flown = closed_loop.fly(run_path, split, progress=progress, reference_flights=theirs)
    theirs = {k: flown["flights"][k] for k in ("rules", "expert")}
    flown_now[run_path] = flown
    return flown

  judged_by = judging_key(d)
  frames = dataset.manifest(base / "dataset")["frames_per_split"]["train"]
  rows = [_row(0, base, frames, fly(base), None)]
  data_dirs, prev, since_best = [], base, 0
  for r in range(1, d.rounds + 1):
    if d.patience and since_best >= d.patience:
      if progress:
        print(f"dagger: {since_best} rounds without a better val flight; stopping after round "
              f"{r - 1}")
      break
    run_path = round_dir(base, r)
    recorded = record_round(cfg, prev, run_path / "data", r, progress)
    data_dirs.append(run_path / "data")
    dataset.link_dataset(run_path, base / "dataset")
    if progress:
      print(f"dagger round {r}: the model of {prev.name} reached a victim without collision in "
            f"{100 * recorded['model']['success_rate']:.1f}% of {recorded['num_episodes']} "
            f"{'fresh' if d.scenes == 'fresh' else 'train'} scenes; training on "
            f"{len(data_dirs)} recording(s) + the dataset")
    train_round(round_config(cfg), run_path, progress, data_dirs, init_from=prev)
    frames += recorded["num_frames"]
    flies = d.fly_rounds == "all" or r == d.rounds
    rows.append(_row(r, run_path, frames, fly(run_path) if flies else None, recorded))
    prev = run_path
    if split in CHOOSE_BY and judged_by in rows[-1]:
      best_so_far = max(row.get(judged_by, -1.0) for row in rows[:-1])
      since_best = 0 if rows[-1][judged_by] > best_so_far else since_best + 1
  write_rounds(base / "dagger", rows, f"DAgger rounds of {base} (flown: {split} scenes)", split)
  if len(rows) > 1:
    _link(base / "dagger" / "last", round_dir(base, rows[-1]["round"]))
  last = round_dir(base, rows[-1]["round"]) if len(rows) > 1 else base
  if last in flown_now:     # one flight of the last model beside the expert, as a video
    env = Env(cfg)
    f = flown_now[last]["flights"]
    movie = closed_loop.write_video(env, Camera(env), np.asarray(ids), f["model"], f["expert"],
                                    last / "fly" / f"{split}.mp4")
    if progress:
      print(f"a flight of the last model beside the expert: {movie}")
  if split in CHOOSE_BY:   # rounds are not monotone (results.md, "Closed loop"): pick by flying
    best = best_round(rows, judged_by)
    _link(base / "dagger" / "best", round_dir(base, best) if best else base)
    if progress:
      print(f"best round by its {split} flights: {best} ({base / 'dagger' / 'best'})")
  return rows


def judging_key(d) -> str:
  """The column of a round's row that chooses the best round and stops the rounds
  (`dagger.choose_by`): the reached-first rate of the pilot the rounds record (the model
  alone, or over the rules with `record_over_rules`), or of the model over the rules."""
  over = d.choose_by == "over_rules" or d.record_over_rules
  return "over_rules_reached_first" if over else "fly_reached_first"


def best_round(rows: list[dict], key: str) -> int:
  """The round of the rows (those flown) with the highest `key`, the first of equals."""
  return max((row for row in rows if key in row), key=lambda row: row[key])["round"]


def _link(link: pathlib.Path, run: pathlib.Path) -> None:
  """A relative link to a round's run (what `evaluate`, `fly`, `export` take next)."""
  if not distributed.is_writer():    # process 0 makes it
    return
  if link.is_symlink():
    link.unlink()
  if not link.exists():          # a folder of the user's own is left alone
    link.symlink_to(os.path.relpath(run, link.parent), target_is_directory=True)


def write_rounds(out: pathlib.Path, rows: list[dict], title: str, split: str = "val") -> None:
  """rounds.json, a markdown table and a picture of the rounds."""
  out.mkdir(parents=True, exist_ok=True)
  write_results(out, "rounds", rows)
  keys = list(dict.fromkeys(k for r in rows for k in r))
  atomic_write(out / "rounds.md",
               ("\n".join([f"# {title}", "", *markdown_table(rows, keys)]) + "\n").encode())
  plots.plot_rounds(out / "rounds.png", rows, title, split)
