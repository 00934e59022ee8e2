"""Dataset regeneration: batches of worlds stepped in parallel, written as verified shards.

Layout of DIR/dataset/:
  config.json            the config that made it (a rerun with another config is refused)
  batch-00000.json       per batch: its shard files and sha256 (written after the shards)
  {split}-00000.npz      frames of one batch's episodes of one split
  manifest.json          written last: config, seed, splits, counts per action, shards + sha256
  overview.png           a top-down map of one scene with the expert's path, and its depth frames
"""

from __future__ import annotations

import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from jaxnav import schema
from jaxnav.data import config as data_config
from jaxnav.data import dataset, episodes, overview, recorder
from jaxnav.data.dataset import MANIFEST, SPLITS
from jaxnav.errors import DataError
from jaxnav.files import atomic_write, read_json, sha256, write_json
from jaxnav.data.shards import write_npz
from jaxnav.render import raycast
from jaxnav.render.camera import Camera, spec_of
from jaxnav.sim import mjcf
from jaxnav.sim.env import Env

def chunk_length(steps: int, limit: int = 16) -> int:
  """The largest divisor of steps up to limit: one compiled chunk, a progress update per chunk."""
  return max(d for d in range(1, min(steps, limit) + 1) if steps % d == 0)


def data_config_json(cfg) -> str:
  """The saved JSON of what a dataset depends on (`data.config.SECTIONS`)."""
  return schema.dump(cfg, data_config.NAMES)


def prepare_dir(out: pathlib.Path, cfg) -> bool:
  """Creates out or checks it holds the same config. Returns True when resuming."""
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
    if schema.migrate(saved, f"'{cfg_file}'") != schema.migrate(json.loads(cfg_json)):
      raise DataError(f"'{out}' holds a dataset made with a different config; refusing to overwrite it. "
                      "Use a new --workdir, or delete that folder yourself.")
    return True
  out.mkdir(parents=True, exist_ok=True)
  atomic_write(out / "config.json", cfg_json.encode())
  return False


def finished_manifest(out: pathlib.Path, progress: bool = True) -> dict | None:
  """The manifest of a finished recording in out; None when there is none yet or when it is
  damaged: it only sums up the verified shards, so the caller rebuilds it from them."""
  if not (out / MANIFEST).is_file():
    return None
  try:
    return dataset.manifest(out)
  except DataError:
    if progress:
      print(f"'{out / MANIFEST}' is damaged: writing it again from the verified shards")
    return None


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
  """
  dcfg = env.cfg.data
  width = min(dcfg.worlds_per_batch, ids.size)
  shards, dropped = [], 0
  bar = tqdm(total=ids.size * dcfg.steps_per_episode, unit="frame", disable=not progress,
             desc=desc, smoothing=0.1)
  t0 = time.time()
  for b in range(-(-ids.size // width)):
    batch = ids[b * width:(b + 1) * width]
    real = batch.size
    done = _batch_done(out, b)
    if done is not None:
      shards.extend(done)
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
    flat, keep = _episode_frames(frames, batch, dcfg.min_episode_frames)
    flat = _with_intrinsics(flat, spec_of(env.cfg.camera))
    dropped += int((~keep).sum())
    names = np.array([split_of[int(e)] for e in flat["episode"]], dtype=object)
    info = []
    for split in SPLITS:
      sel = names == split
      if not sel.any():
        continue
      name = f"{split}-{b:05d}.npz"
      digest = write_npz(out / name, {k: v[sel] for k, v in flat.items()})
      info.append(dict(file=name, split=split, sha256=digest, frames=int(sel.sum()),
                       episodes=sorted(int(e) for e in np.unique(flat["episode"][sel]))))
    write_json(out / f"batch-{b:05d}.json", info)
    shards.extend(info)
  bar.close()
  return shards, dropped


def generate(cfg, out_dir: str | pathlib.Path, export_scenes: int = 0, progress: bool = True) -> dict:
  """Generates (or resumes) the dataset of cfg in out_dir; returns the manifest."""
  schema.validate(cfg, data_config.SECTIONS)
  out = pathlib.Path(out_dir)
  man = finished_manifest(out, progress) if prepare_dir(out, cfg) else None
  if man is not None:                                       # same config, already complete
    if export_scenes:
      export_scene_files(cfg, out, export_scenes)
    return man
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
                                   jax.jit(init), recorder.make_chunk_fn(env, Camera(env), chunk), chunk,
                                   progress)
  seconds = time.time() - t0

  man = manifest_of(cfg, env, out, shards, splits, dropped)
  write_json(out / MANIFEST, man)
  try:
    overview.plot_overview(cfg, out, out / "overview.png", env=env)
  except DataError:
    pass
  if export_scenes:
    export_scene_files(cfg, out, export_scenes, env)
  if progress:
    print(f"wrote {man['num_frames']} frames of {man['num_episodes']} episodes to {out} "
          f"in {seconds:.1f} s; expert reached a victim without collision in "
          f"{100 * man['expert']['success_rate']:.1f}% of episodes")
  return man


def manifest_of(cfg, env: Env, out: pathlib.Path, shards, splits, dropped,
                pilot: str = "expert") -> dict:
  """The manifest of recorded shards: config, splits, label counts, shards + sha256, and the
  outcomes of the recorded flights under `pilot` (who flew them)."""
  names = env.action_names
  counts = np.zeros(len(names), np.int64)
  executed = np.zeros(len(names), np.int64)
  episodes = {}
  for s in shards:
    arr = np.load(out / s["file"], allow_pickle=False)
    counts += np.bincount(arr["label"], minlength=len(names))
    executed += np.bincount(arr["executed"], minlength=len(names))
    for e in np.unique(arr["episode"]):
      sel = arr["episode"] == e
      episodes[int(e)] = dict(collided=bool(arr["collision"][sel].any()),
                              reached=int(arr["reached"][sel].sum()), frames=int(sel.sum()))
  success = [v["reached"] > 0 and not v["collided"] for v in episodes.values()]
  spec = spec_of(env.cfg.camera)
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
                  depth_units="uint16 millimetres, 0 = no return"),
      num_objects=env.layout.num_objects,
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
