"""Dataset regeneration: batches of worlds stepped in parallel, written as verified shards.

Layout of DIR/dataset/:
  config.json            the config that made it (a rerun with another config is refused)
  batch-00000.json       per batch: its shard files and sha256 (written after the shards)
  {split}-00000.npz      frames of one batch's episodes of one split
  manifest.json          config, seed, splits, counts per action, shards + sha256
  overview.png           a top-down map of one scene with the expert's path, and its depth frames

A rerun on a finished dataset checks every shard against the manifest and rebuilds the
batches of those damaged or missing (a batch's shards are a pure function of the config and
its episode ids, so they come back byte for byte), and draws overview.png when it is missing.
The command holds the lock of the workdir the dataset is in (`files.workdir_lock`).

In a job of several processes (`jaxnav.distributed`) the batches are dealt round-robin:
process p records batches p, p + N, ... and writes their shards and batch records; once
every process is done, process 0 writes the manifest (every shard's sha256, from the batch
records) and the pictures. The dataset is byte for byte the one of a single process.
"""

from __future__ import annotations

import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from jaxnav import distributed, files, schema
from jaxnav.data import config as data_config
from jaxnav.data import dataset, episodes, overview, recorder
from jaxnav.data.dataset import MANIFEST, SPLITS
from jaxnav.errors import DataError
from jaxnav.files import atomic_write, read_json, sha256, write_json
from jaxnav.data.shards import write_npz
from jaxnav.render import raycast
from jaxnav.render.camera import Camera, check_recording, overflow_fields, spec_of
from jaxnav.sim import mjcf
from jaxnav.sim.env import Env


def camera_of(env: Env) -> Camera:
  """The camera a recording stores frames of: the ideal one, or the `sensor` section's with
  data.sensor_noise."""
  return Camera(env, env.cfg.sensor if env.cfg.data.sensor_noise else None)


def chunk_length(steps: int, limit: int = 16) -> int:
  """The largest divisor of steps up to limit: one compiled chunk, a progress update per chunk."""
  return max(d for d in range(1, min(steps, limit) + 1) if steps % d == 0)


def data_config_json(cfg) -> str:
  """The saved JSON of what a dataset depends on (`data.config.SECTIONS`)."""
  return schema.dump(cfg, data_config.names(cfg))


def finished_work(out: pathlib.Path) -> list[str]:
  """What out holds beside its config.json and hidden temporaries: shards, batch records, the
  manifest, pictures. A folder with none is no dataset yet, whatever config made it."""
  return sorted(p.name for p in out.iterdir()
                if p.name != "config.json" and not p.name.startswith("."))


def prepare_dir(out: pathlib.Path, cfg, progress: bool = True) -> bool:
  """Creates out or checks it holds the same config (a folder of another config that holds
  nothing else, left by a run that failed before its first batch, takes this one's). Returns
  True when resuming."""
  cfg_json = data_config_json(cfg)
  if out.is_symlink() and not out.exists():
    raise DataError(f"'{out}' is a link to '{out.readlink()}', which does not exist (moved, "
                    "deleted, or a relative link copied elsewhere); point it at the dataset or "
                    "remove it.")
  if out.exists() and any(out.iterdir()):
    cfg_file = out / "config.json"
    if not cfg_file.is_file():
      raise DataError(f"'{out}' is not empty and is not a jaxnav dataset; refusing to write into it. "
                      "Pick an empty or new --workdir.")
    saved = read_json(cfg_file, f"it says which config made '{out}', so nothing there can be "
                      f"trusted: delete the folder '{out}' and rerun to generate it again")
    if not schema.same_saved(saved, json.loads(cfg_json), f"'{cfg_file}'"):
      if finished_work(out):
        raise DataError(f"'{out}' holds a dataset made with a different config; refusing to "
                        "overwrite it. Use a new --workdir, or delete that folder yourself.")
      atomic_write(cfg_file, cfg_json.encode())
      if progress:
        print(f"'{out}' held no shard of the config in its config.json: replaced by this config")
      return False
    return True
  out.mkdir(parents=True, exist_ok=True)
  atomic_write(out / "config.json", cfg_json.encode())
  return False


def damaged_shards(out: pathlib.Path, man: dict) -> list[str]:
  """What is wrong with the shards a manifest lists, one line per shard missing or whose
  sha256 differs from the manifest's."""
  bad = []
  for s in man["shards"]:
    path = out / s["file"]
    if not path.is_file():
      bad.append(f"shard '{path}' is missing")
    elif sha256(path) != s["sha256"]:
      bad.append(f"shard '{path}' is damaged (its sha256 differs from the manifest)")
  return bad


def finished_manifest(out: pathlib.Path, progress: bool = True) -> dict | None:
  """The manifest of a finished recording in out, every shard checked against it; None when
  there is none yet, when it is damaged (it only sums up the verified shards, so the caller
  rebuilds it from them) or when a shard is damaged or missing (the caller records its
  batch again, keeping the intact ones)."""
  if not (out / MANIFEST).is_file():
    return None
  try:
    man = dataset.manifest(out)
  except DataError:
    if progress:
      print(f"'{out / MANIFEST}' is damaged: writing it again from the verified shards")
    return None
  bad = damaged_shards(out, man)
  if bad:
    if progress:
      print("\n".join(f"{b}: recording its batch again" for b in bad))
    return None
  return man


def _batch_record(out: pathlib.Path, b: int) -> list:
  """The batch record another process of this job wrote for batch b (verified by it)."""
  return read_json(out / f"batch-{b:05d}.json",
                   f"process {b % distributed.count()} recorded it in this job, so it should be "
                   "there: rerun the same command, which records it again")


def _batch_done(out: pathlib.Path, b: int):
  side = out / f"batch-{b:05d}.json"
  if not side.is_file():
    return None
  try:
    info = read_json(side)
  except DataError:
    return None
  ok = all((out / s["file"]).is_file() and sha256(out / s["file"]) == s["sha256"] for s in info)
  return info if ok else None


def _episode_frames(frames: dict, ids: np.ndarray, min_frames: int):
  """Flattens (W, T, ...) frames to valid frames only; drops episodes shorter than min_frames."""
  alive = frames["alive"]                              # (W, T)
  keep_ep = alive.sum(1) >= min_frames
  mask = alive & keep_ep[:, None]
  out = {k: v[mask] for k, v in frames.items() if k != "alive"}
  out["episode"] = np.broadcast_to(ids[:, None], alive.shape)[mask].astype(np.int32)
  return out, keep_ep


def _with_intrinsics(flat: dict, camera) -> dict:
  flat["intrinsics"] = np.tile(np.asarray(raycast.intrinsics(camera), np.float32),
                               (flat["label"].shape[0], 1))
  return flat


def record_batches(env: Env, out: pathlib.Path, ids: np.ndarray, split_of: dict, init, run_chunk,
                   chunk: int, progress: bool = True, desc: str = "generate") -> tuple[list, int]:
  """Records episodes `ids` in batches of `data.worlds_per_batch` worlds, each written as one
  verified shard per split (`{split}-{batch:05d}.npz`) and a batch record; batches already
  written and intact are kept (resume).

  split_of: episode id -> split name. init(ids (W,)) -> (models, states, memories, keys);
  run_chunk(models, states, memories, keys) -> the same and frames of `chunk` steps
  (`recorder.make_chunk_fn`). Returns (shard records, episodes dropped as too short).

  In a job of several processes each records its own batches (`distributed.owned`), and
  every process returns the records of all of them once all are written.
  """
  dcfg = env.cfg.data
  width = min(dcfg.worlds_per_batch, ids.size)
  num_batches = -(-ids.size // width)
  mine = distributed.owned(num_batches)
  records = {}
  bar = tqdm(total=sum(ids[b * width:(b + 1) * width].size for b in mine) * dcfg.steps_per_episode,
             unit="frame", disable=not progress, desc=desc, smoothing=0.1)
  t0 = time.time()
  for b in mine:
    batch = ids[b * width:(b + 1) * width]
    real = batch.size
    done = _batch_done(out, b)
    if done is not None:
      records[b] = done
      bar.update(real * dcfg.steps_per_episode)
      continue
    padded = np.concatenate([batch, np.full(width - real, batch[-1])])
    models, *carry = init(jnp.asarray(padded, jnp.int32))
    parts = []
    for _ in range(dcfg.steps_per_episode // chunk):
      *carry, frames = run_chunk(models, *carry)
      parts.append(jax.device_get(frames))
      bar.update(real * chunk)
      bar.set_postfix(worlds=width, fps=f"{bar.n / max(time.time() - t0, 1e-9):.0f}")
    frames = {k: np.concatenate([p[k] for p in parts], axis=1)[:real] for k in parts[0]}
    flat, _ = _episode_frames(frames, batch, dcfg.min_episode_frames)
    # a camera that dropped in-view geometry in too many frames fails at its first batch
    check_recording(flat, env.cfg.camera, f"batch {b} of '{out}'", warn=False)
    flat = _with_intrinsics(flat, spec_of(env.cfg.camera))
    names = np.array([split_of[int(e)] for e in flat["episode"]], dtype=object)
    info = []
    for split in SPLITS:
      sel = names == split
      if not sel.any():
        continue
      name = f"{split}-{b:05d}.npz"
      digest = write_npz(out / name, {k: v[sel] for k, v in flat.items()}, own=True)
      info.append(dict(file=name, split=split, sha256=digest, frames=int(sel.sum()),
                       episodes=sorted(int(e) for e in np.unique(flat["episode"][sel]))))
    write_json(out / f"batch-{b:05d}.json", info, own=True)
    records[b] = info
  bar.close()
  if distributed.count() > 1:
    distributed.barrier(f"the batches of '{out}'")
    records.update({b: _batch_record(out, b) for b in range(num_batches) if b not in records})
  shards = [s for b in range(num_batches) for s in records[b]]
  # episodes too short are in no shard; counted over every batch (kept ones too), as a
  # single uninterrupted run counts them
  dropped = ids.size - len({e for s in shards for e in s["episodes"]})
  return shards, dropped


def generate(cfg, out_dir: str | pathlib.Path, export_scenes: int = 0, progress: bool = True) -> dict:
  """Generates (or resumes, or repairs) the dataset of cfg in out_dir; returns the manifest.
  Holds the lock of out_dir's parent (the workdir) meanwhile."""
  schema.validate(cfg, data_config.SECTIONS)
  out = pathlib.Path(out_dir)
  with files.workdir_lock(out.parent):
    return _generate(cfg, out, export_scenes, progress)


def _generate(cfg, out: pathlib.Path, export_scenes: int, progress: bool) -> dict:
  def finished():                 # on process 0 in a job; the others learn the answer
    man = finished_manifest(out, progress) if prepare_dir(out, cfg, progress) else None
    if man is not None:                                     # same config, already complete
      write_overview(cfg, out)    # a kill between the manifest and the picture
      if export_scenes:
        export_scene_files(cfg, out, export_scenes)
    return man

  if distributed.first(f"the dataset '{out}'", lambda: finished() is not None):
    return dataset.manifest(out)
  env = Env(cfg)
  dcfg = cfg.data
  splits = episodes.split_of_episodes(dcfg.num_episodes, dcfg.split_fractions)
  split_of = {e: name for name, r in splits.items() for e in r}
  chunk = chunk_length(dcfg.steps_per_episode)

  def init(ids):
    models, states, keys = episodes.init_batch(env, cfg.seed, ids)
    return models, states, (), keys

  t0 = time.time()
  shards, dropped = record_batches(env, out, np.arange(dcfg.num_episodes), split_of,
                                   jax.jit(init), recorder.make_chunk_fn(env, camera_of(env), chunk), chunk,
                                   progress)
  seconds = time.time() - t0

  def summed_up():                # on process 0 in a job, once every batch is written
    man = manifest_of(cfg, env, out, shards, splits, dropped)
    write_json(out / MANIFEST, man)
    write_overview(cfg, out, env)
    if export_scenes:
      export_scene_files(cfg, out, export_scenes, env)
    if progress:
      print(f"wrote {man['num_frames']} frames of {man['num_episodes']} episodes to {out} "
            f"in {seconds:.1f} s; expert reached a victim without collision in "
            f"{100 * man['expert']['success_rate']:.1f}% of episodes")
    return man

  return distributed.first(f"the manifest of '{out}'", summed_up, share=False) or dataset.manifest(out)


def write_overview(cfg, out: pathlib.Path, env: Env | None = None) -> None:
  """out/overview.png from the finished dataset, unless it is there already."""
  path = out / "overview.png"
  if path.is_file():
    return
  try:
    overview.plot_overview(cfg, out, path, env=env)
  except DataError:
    pass


def manifest_of(cfg, env: Env, out: pathlib.Path, shards, splits, dropped,
                pilot: str = "expert") -> dict:
  """The manifest of recorded shards: config, splits, label counts, shards + sha256, and the
  outcomes of the recorded flights under `pilot` (who flew them)."""
  names = env.action_names
  counts = np.zeros(len(names), np.int64)
  executed = np.zeros(len(names), np.int64)
  overflows = {name: [np.zeros((0, 4), np.int32)] for name in overflow_fields(env.cfg.camera)}
  episodes = {}
  for s in shards:
    arr = np.load(out / s["file"], allow_pickle=False)
    counts += np.bincount(arr["label"], minlength=len(names))
    executed += np.bincount(arr["executed"], minlength=len(names))
    for name, parts in overflows.items():
      parts.append(arr[name])
    for e in np.unique(arr["episode"]):
      sel = arr["episode"] == e
      episodes[int(e)] = dict(collided=bool(arr["collision"][sel].any()),
                              reached=int(arr["reached"][sel].sum()), frames=int(sel.sum()))
  success = [v["reached"] > 0 and not v["collided"] for v in episodes.values()]
  spec = spec_of(env.cfg.camera)
  overflow = check_recording({k: np.concatenate(v) for k, v in overflows.items()}, env.cfg.camera,
                             f"'{out}'")
  fx, fy, cx, cy = raycast.intrinsics(spec)
  return dict(
      format="jaxnav-dataset-1", config=json.loads(data_config_json(cfg)), seed=int(cfg.seed),
      action_names=names, num_frames=int(counts.sum()), num_episodes=len(episodes),
      dropped_short_episodes=dropped,
      splits={k: [e for e in r if e in episodes] for k, r in splits.items()},
      frames_per_split={k: int(sum(s["frames"] for s in shards if s["split"] == k)) for k in SPLITS},
      label_counts=dict(zip(names, counts.tolist())),
      executed_counts=dict(zip(names, executed.tolist())),
      camera=dict(width=spec.width, height=spec.height, fovy_deg=spec.fovy_deg,
                  max_range_m=spec.max_range_m, fx=fx, fy=fy, cx=cx, cy=cy,
                  depth_units="uint16 millimetres, 0 = no return",
                  ring_pixels=int(env.cfg.camera.ring_pixels),
                  ring_directions=int(env.cfg.camera.ring_directions),
                  ring_range_m=float(env.cfg.camera.ring_range_m)),
      num_objects=env.layout.num_objects, **overflow,
      **{pilot: dict(success_rate=float(np.mean(success)) if success else 0.0,
                     collision_rate=float(np.mean([v["collided"] for v in episodes.values()]))
                     if episodes else 0.0,
                     victims_reached=int(sum(v["reached"] for v in episodes.values())))},
      shards=sorted(shards, key=lambda s: s["file"]))


def export_scene_files(cfg, out: pathlib.Path, count: int, env: Env | None = None) -> list[pathlib.Path]:
  """Standalone MJCF files of the first `count` episodes' scenes (open them in MuJoCo's viewer)."""
  env = env or Env(cfg)
  folder = out / "scenes"
  folder.mkdir(exist_ok=True)
  sample = episodes.scene_sampler(env, cfg.seed)
  paths = []
  for e in range(min(count, cfg.data.num_episodes)):
    scene = jax.tree.map(np.asarray, sample(jnp.int32(e)))
    half = scene.start_yaw / 2
    quat = np.array([np.cos(half), 0.0, 0.0, np.sin(half)])
    path = folder / f"episode_{e:05d}.xml"
    path.write_text(mjcf.build_mjcf(env.layout, cfg, scene, (scene.start_pos, quat)))
    paths.append(path)
  return paths
