"""A video of one flight: the learned pilot beside the expert over the same scene, seen from above,
with the depth frame the model saw at every step (MP4, written with OpenCV)."""

from __future__ import annotations

import pathlib

import cv2
import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import transforms as tf
from jaxnav.data import episodes, recorder
from jaxnav.figures import plt
from jaxnav.files import temporary_name
from jaxnav.render import memory
from jaxnav.scene import layout as L


def _frame_of(fig, background, moving) -> np.ndarray:
  """The figure as a BGR image: the still background (drawn once) with only the `moving`
  artists drawn over it (blitting: the ~500 obstacle patches are not drawn again each step)."""
  fig.canvas.restore_region(background)
  for artist in moving:
    fig.draw_artist(artist)
  rgba = np.asarray(fig.canvas.buffer_rgba())
  return cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGR)


def ring_rays(xy: np.ndarray, yaw: float, clear: np.ndarray) -> np.ndarray:
  """(3 D, 2) one polyline of the ring's D headings seen from above: from the drone at `xy`
  out to its clearance `clear` (D,) m in each heading, counterclockwise from the drone's
  forward (`render.ring`), at heading `yaw` (rad), the rays apart by rows of NaN."""
  clear = np.asarray(clear, np.float64)
  angle = yaw + memory.bearings(clear.size)
  tips = np.asarray(xy, np.float64) + clear[:, None] * np.stack([np.cos(angle), np.sin(angle)], -1)
  gap = np.full_like(tips, np.nan)
  return np.stack([np.broadcast_to(xy, tips.shape), tips, gap], 1).reshape(-1, 2)


def flight_video(env, camera, episode: int, actions: np.ndarray, collisions: np.ndarray,
                 expert_pos: np.ndarray, outcome: str, path: pathlib.Path,
                 fps: int = 10) -> pathlib.Path:
  """Writes path (.mp4): episode `episode` flown by `actions` (the model's, (steps,)) replayed
  step by step up to its first collision (`collisions` (steps,) bool), beside the expert's
  path `expert_pos` (steps, 3) over the same scene.

  Left: the site from above within 12 m of the flight (obstacles as their footprints, the
  birds where they are, the victim), the model's path so far in blue and the expert's whole
  path dotted grey, and where the camera has a ring of range cameras, its clearance in each
  heading as rays from the drone (`ring_rays`). Right: the depth frame the model saw and the
  action it flew next.
  """
  cfg = env.cfg
  replay = jax.jit(lambda e, a: recorder.replay(env, camera, cfg.seed, e, a))  # any episode
  frames = jax.device_get(replay(jnp.int32(episode), jnp.asarray(actions, jnp.int32)))
  scene = jax.tree.map(np.asarray, episodes.scene_sampler(env, cfg.seed)(jnp.int32(episode)))
  pos, birds, depth = frames["pos"], frames["birds"], frames["depth_mm"]
  hits = np.flatnonzero(np.asarray(collisions))
  steps = int(hits[0]) + 1 if hits.size else len(actions)
  names = env.action_names

  fig = plt.figure(figsize=(9.6, 4.8), dpi=100)
  ax, ad = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
  lo = np.minimum(pos[:steps, :2].min(0), expert_pos[:, :2].min(0)) - 6.0
  hi = np.maximum(pos[:steps, :2].max(0), expert_pos[:, :2].max(0)) + 6.0
  slot_class = env.layout.slot_classes()
  for c_id, name in enumerate(L.CLASSES):
    idx = np.flatnonzero(slot_class == c_id)
    if idx.size:
      radius = scene.geom_size[idx, 0] + (0.3 * scene.geom_size[idx, 1] if name == "fallen" else 0)
      for (x, y), r in zip(scene.geom_pos[idx, :2], radius):
        ax.add_patch(plt.Circle((x, y), r, color=L.CLASSES[name][1][:3], alpha=0.5, lw=0))
  ax.plot(expert_pos[:, 0], expert_pos[:, 1], ":", color="0.4", lw=1.2, label="expert")
  ax.scatter(scene.victims[:, 0], scene.victims[:, 1], marker="*", s=160, c="tab:red", zorder=5,
             label="victims")
  path_line, = ax.plot([], [], "-", color="tab:blue", lw=2, label="model")
  drone, = ax.plot([], [], "o", color="tab:blue", ms=6)
  bird_dots, = ax.plot([], [], "o", color="k", ms=4, label="birds")
  ring = frames.get("ring")
  if ring is not None:
    yaw = np.asarray(jax.vmap(tf.quat_yaw)(jnp.asarray(frames["quat"])))
    rays, = ax.plot([], [], "-", color="tab:orange", lw=0.8,
                    label=f"ring's clearance (up to {cfg.camera.ring_range_m:g} m)")
  ax.set_xlim(lo[0], hi[0]); ax.set_ylim(lo[1], hi[1]); ax.set_aspect("equal")
  ax.set_xlabel("x (m)"); ax.set_ylabel("y (m)")
  ax.legend(loc="upper right", fontsize=7)
  image = ad.imshow(np.zeros(depth.shape[1:]), cmap="turbo_r", vmin=0, vmax=cfg.camera.max_range_m)
  ad.axis("off")
  fig.colorbar(image, ax=ad, fraction=0.046, label="z-depth (m); no return at the far end")
  title = fig.suptitle("")                    # laid out empty: the text may overhang the rect
  fig.tight_layout(rect=(0, 0, 1, 0.93))
  title.set_text(f"episode {episode}: the model {outcome}")
  moving = (path_line, drone, bird_dots, image, ad.title) + (() if ring is None else (rays,))
  for artist in moving:
    artist.set_animated(True)     # left out of the background, drawn each step
  fig.canvas.draw()
  background = fig.canvas.copy_from_bbox(fig.bbox)

  path = pathlib.Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  tmp = temporary_name(path).with_suffix(".mp4")
  writer = None
  try:
    for t in range(steps):
      path_line.set_data(pos[:t + 1, 0], pos[:t + 1, 1])
      drone.set_data([pos[t, 0]], [pos[t, 1]])
      bird_dots.set_data(birds[t, :, 0], birds[t, :, 1])
      if ring is not None:
        line = ring_rays(pos[t, :2], float(yaw[t]), ring[t])
        rays.set_data(line[:, 0], line[:, 1])
      d = depth[t].astype(np.float32) / 1000.0
      image.set_data(np.where(d > 0, d, cfg.camera.max_range_m))
      ad.set_title(f"step {t} ({t * cfg.sim.control_dt_s:.1f} s): the model flies "
                   f"{names[int(actions[t])]}", fontsize=9)
      img = _frame_of(fig, background, moving)
      if writer is None:
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                                 (img.shape[1], img.shape[0]))
      writer.write(img)
  except BaseException:
    if writer is not None:
      writer.release()
    tmp.unlink(missing_ok=True)
    raise
  finally:
    plt.close(fig)
  writer.release()
  tmp.replace(path)
  return path
