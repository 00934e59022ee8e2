"""A run's data: DIR/dataset (generated when missing), its frames labelled and laid out as windows."""

from __future__ import annotations

import json
import pathlib

import jax.numpy as jnp
import ml_collections
import numpy as np

from jaxnav import models
from jaxnav.data import dataset
from jaxnav.data.generate import generate
from jaxnav.errors import DataError
from jaxnav.render import memory, ring
from jaxnav.render.camera import spec_of
from jaxnav.sim import config as sim_config
from jaxnav.training import labels, parallel, windows


def load_splits(cfg, data_dir, names, splits=("train", "val"), noisy_train: bool = True,
                extra_train=(), mesh=None, progress: bool = False):
  """{split: windows.Split}, training labels corrupted by train.label_noise when noisy_train.

  Every split's labels are train.teacher's (`labels.teacher_labels`);
  with train.rules_prior > 0 the rules' action on each frame is kept beside them (`rules`),
  with train.bird_weight != 1 the train windows' loss weights (`labels.bird_weights`), and
  with model.bird_headings the bird head's targets (`labels.bird_nearness`).
  extra_train: more recordings (DAgger rounds) whose train frames join the train split.
  mesh: a `parallel.data_mesh`: splits held on the device are put whole on each of its devices.
  progress: a bar while the rules label a split.
  """
  out = {}
  for name in splits:
    sources = [(data_dir, name)] + ([(d, "train") for d in extra_train] if name == "train" else [])
    parts = [dataset.load_split(d, part, mapped=True) for d, part in sources]  # depth: lazily
    frames = parts[0] if len(parts) == 1 else dataset.concat_recordings(parts, cfg.data.num_episodes)
    if cfg.train.teacher != "expert" or cfg.train.rules_prior > 0:
      # no episode spans two parts, so labelling each alone gives the labels of the whole
      by_rules = np.concatenate([stored_rules_labels(cfg, d, part, frames_, progress)
                                 for (d, part), frames_ in zip(sources, parts)])
      frames = (dict(frames, label=labels.teacher_labels(cfg, frames, by_rules))
                if cfg.train.teacher != "expert" else dict(frames, rules=by_rules))
    train_labels, weights = None, None
    if name == "train" and cfg.train.bird_weight != 1.0:   # per part, as the rules' labels
      weights = np.concatenate([stored_bird_weights(cfg, d, part, frames_)
                                for (d, part), frames_ in zip(sources, parts)])
    birds = None
    if name == "train" and cfg.model.bird_headings:   # the bird head's targets, per part
      birds = np.concatenate([stored_bird_nearness(cfg, d, part, frames_)
                              for (d, part), frames_ in zip(sources, parts)])
    if name == "train" and noisy_train:
      train_labels = labels.noisy_labels(frames["label"], frames["victim"], action_table(cfg, names),
                                    cfg.train.label_noise, cfg.train.label_noise_mode,
                                    cfg.train.seed)
    on_device = windows.split_bytes(frames) <= cfg.train.device_data_max_mb * 2**20
    clearance = None
    if cfg.model.memory_frames:   # replayed per part too: each episode's memory starts empty
      clearance = np.concatenate([stored_clearance(cfg, d, part, frames_)
                                  for (d, part), frames_ in zip(sources, parts)])
    if cfg.model.ring:                                        # and the ring's
      if "ring" not in frames:
        raise DataError(f"the {name} frames of '{data_dir}' hold no ring clearance, but the model "
                        "reads it (model.ring): a recording made without camera.ring_pixels")
      clearance = np.asarray(ring.nearer(None if clearance is None else jnp.asarray(clearance),
                                         jnp.asarray(np.asarray(frames["ring"], np.float32))))
    out[name] = windows.Split(frames, cfg.train.seq_len, labels=train_labels, on_device=on_device,
                              put=lambda x: parallel.replicate(x, mesh),
                              prefetch=cfg.train.prefetch_batches, clearance=clearance,
                              weights=weights, birds=birds)
  return out


_STORED: dict = {}   # per stored split, what `_per_stored_split` computed; small: a few numbers per frame


def _per_stored_split(what: str, data_dir, split: str, settings: dict, compute) -> np.ndarray:
  """compute() of the frames of `split` stored in data_dir (a dataset or a DAgger recording),
  once per process: a DAgger round loads the dataset's splits and every earlier recording
  again. The memo's key is `what`, the folder, the split, its shards' sha256s and the
  `settings` the result depends on, so a changed file or setting computes it again."""
  shards = tuple(s["sha256"] for s in dataset.manifest(data_dir)["shards"] if s["split"] == split)
  key = (what, str(pathlib.Path(data_dir).resolve()), split, shards,
         json.dumps(settings, sort_keys=True, default=str))
  if key not in _STORED:
    _STORED[key] = compute()
  return _STORED[key]


def stored_rules_labels(cfg, data_dir, split: str, frames: dict, progress: bool = False) -> np.ndarray:
  """`labels.rules_labels` of a stored split's frames, once per process (`_per_stored_split`),
  again when any config section the rules read changes (all but train, dagger, model)."""
  rest = {k: v for k, v in cfg.to_dict().items() if k not in ("train", "dagger", "model")}
  return _per_stored_split("rules", data_dir, split, rest,
                           lambda: labels.rules_labels(cfg, frames, progress))


def stored_bird_weights(cfg, data_dir, split: str, frames: dict) -> np.ndarray:
  """`labels.bird_weights` of a stored split's frames at train.bird_weight and bird_radius_m,
  once per process (`_per_stored_split`): every round reads the birds of each recording so
  far again otherwise."""
  t = cfg.train
  return _per_stored_split(
      "bird_weights", data_dir, split, dict(weight=t.bird_weight, radius_m=t.bird_radius_m),
      lambda: labels.bird_weights(frames, t.bird_weight, t.bird_radius_m))


def stored_bird_nearness(cfg, data_dir, split: str, frames: dict) -> np.ndarray:
  """`labels.bird_nearness` of a stored split's frames in model.bird_headings at
  train.bird_aux_range_m, once per process (`_per_stored_split`)."""
  headings, range_m = cfg.model.bird_headings, cfg.train.bird_aux_range_m
  return _per_stored_split("bird_nearness", data_dir, split,
                           dict(headings=headings, range_m=range_m),
                           lambda: labels.bird_nearness(frames, headings, range_m))


def stored_clearance(cfg, data_dir, split: str, frames: dict) -> np.ndarray:
  """(N, D) the remembered clearance (`render.memory.clearance_of_frames`) of a stored split's
  frames for the model of cfg (`model.memory_frames > 0`), once per process
  (`_per_stored_split`), again for another memory or camera."""
  remember = models.memory_spec(cfg.model)
  return _per_stored_split(
      "clearance", data_dir, split, dict(memory=remember._asdict(), camera=cfg.camera.to_dict()),
      lambda: memory.clearance_of_frames(remember, spec_of(cfg.camera), frames))


def prepare_dataset(cfg, workdir, progress: bool = True) -> pathlib.Path:
  """DIR/dataset, generated first when absent; DataError when it was made with another config."""
  out = pathlib.Path(workdir) / "dataset"
  if not (out / dataset.MANIFEST).is_file() and progress:
    print(f"no dataset in {out}: generating it first")
  generate(cfg, out, progress=progress)
  return out


def with_dataset(cfg, man: dict) -> ml_collections.ConfigDict:
  """A copy of cfg with the model's fields that the dataset fixes: its number of actions
  (model.num_actions), its depth range (model.depth_max_m = the camera's max_range_m),
  whether it reads the ring's clearance (model.ring: the camera had a ring) and the time
  between its frames (model.frame_dt_s = sim.control_dt_s)."""
  cfg = ml_collections.ConfigDict(cfg.to_dict())
  cfg.model.num_actions = len(man["action_names"])
  cfg.model.depth_max_m = float(man["camera"]["max_range_m"])
  camera = man["camera"]       # a ring's headings: four where the manifest does not say
  cfg.model.ring = (int(camera.get("ring_directions", ring.DIRECTIONS))
                    if camera.get("ring_pixels", 0) else 0)
  cfg.model.frame_dt_s = float(cfg.sim.control_dt_s)
  return cfg


def action_table(cfg, names: list[str]) -> np.ndarray:
  """(K, 4) vx, vy, vz, yaw rate of the actions in label order."""
  table = sim_config.action_table(cfg.sim)
  order = sim_config.action_names(cfg.sim)
  return table[[order.index(n) for n in names]]
