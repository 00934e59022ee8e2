"""The picture `generate` writes: a top-down map of one scene with the expert's path, and its depth frames."""

from __future__ import annotations

import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.data import episodes
from jaxnav.data.dataset import load_split, manifest
from jaxnav.scene import layout as L
from jaxnav.figures import plt, save_figure
from jaxnav.sim.env import Env


def plot_overview(cfg, dataset_dir: pathlib.Path, out_png: pathlib.Path, episode: int | None = None,
                  num_frames: int = 8, env: Env | None = None) -> pathlib.Path:
  man = manifest(dataset_dir)
  split = next(s for s in ("train", "val", "test") if man["splits"][s])
  frames = load_split(dataset_dir, split)
  episode = man["splits"][split][0] if episode is None else episode
  sel = frames["episode"] == episode
  env = env or Env(cfg)
  scene = jax.tree.map(np.asarray, episodes.scene_sampler(env, cfg.seed)(jnp.int32(episode)))

  fig = plt.figure(figsize=(14, 8.5))
  grid = fig.add_gridspec(2, num_frames, height_ratios=[4, 1])
  ax = fig.add_subplot(grid[0, :])
  classes = list(L.CLASSES)
  slot_class = env.layout.slot_classes()
  for c_id, name in enumerate(classes):
    idx = np.where(slot_class == c_id)[0]
    if not idx.size:
      continue
    size = scene.geom_size[idx]
    radius = size[:, 0] if name != "fallen" else size[:, 0] + 0.3 * size[:, 1]
    ax.scatter(scene.geom_pos[idx, 0], scene.geom_pos[idx, 1], s=(radius * 12) ** 2,
               c=[L.CLASSES[name][1]], alpha=0.45, label=f"{name} ({idx.size})", edgecolors="none")
  pos = frames["pos"][sel]
  ax.plot(pos[:, 0], pos[:, 1], "-", c="tab:blue", lw=2, label="drone (expert)")
  ax.plot(pos[0, 0], pos[0, 1], "o", c="tab:blue", ms=9)
  birds = frames["birds"][sel]
  for b in range(birds.shape[1]):
    ax.plot(birds[:, b, 0], birds[:, b, 1], "-", c="k", lw=0.8, alpha=0.6,
            label="birds" if b == 0 else None)
  ax.scatter(scene.victims[:, 0], scene.victims[:, 1], marker="*", s=250, c="tab:red", zorder=5,
             label="victims (in order)")
  for i, v in enumerate(scene.victims):
    ax.annotate(str(i), v[:2], textcoords="offset points", xytext=(6, 6), color="tab:red")
  collided = frames["collision"][sel].any()
  ax.set_title(f"episode {episode} ({split}): {sel.sum()} frames, victims reached "
               f"{int(frames['reached'][sel].sum())}, {'COLLIDED' if collided else 'no collision'}")
  half = cfg.scene.area_m / 2
  ax.set_xlim(-half, half); ax.set_ylim(-half, half); ax.set_aspect("equal")
  ax.set_xlabel("x (m)"); ax.set_ylabel("y (m)")
  ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)

  names = man["action_names"]
  picks = np.linspace(0, sel.sum() - 1, num_frames).astype(int)
  depth = frames["depth_mm"][sel]
  for i, k in enumerate(picks):
    a = fig.add_subplot(grid[1, i])
    d = depth[k].astype(np.float32) / 1000.0
    a.imshow(np.where(d > 0, d, np.nan), cmap="turbo_r", vmin=0, vmax=cfg.camera.max_range_m)
    a.set_title(f"t={k} {names[frames['label'][sel][k]]}", fontsize=8)
    a.axis("off")
  fig.tight_layout()
  return save_figure(fig, out_png, dpi=90, tight=False)
