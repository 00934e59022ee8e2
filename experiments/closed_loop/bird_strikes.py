"""Where were the birds that hit the pilots, and what were the pilots doing when they came?

  python experiments/closed_loop/bird_strikes.py --workdir=RUN[,RUN...] [--split=tune]
                                                 [--episodes=200] [--rules_prior=W]
                                                 [--out=runs/bird_strikes]

Flies each run's model (checkpoint 'best' of RUN, alone and over the rules at W nats, by
default its `dagger.rules_prior`), the rule-based pilot and the expert over the split's
scenes, recording where every bird is at every step. Each flight whose first collision is
a bird (a bird strike, as `flights.outcomes` counts them) is followed back from the strike:
where the bird that hit was 1 s and 0.5 s before (its range and bearing from the drone's
heading), whether the depth camera's view held it then (its frustum, to
`camera.max_range_m`), and the action the pilot flew then and into the strike.

Prints one row per pilot and writes bird_strikes.json and bird_strikes.png (the striking
birds around the drone 1 s and 0.5 s before, heading up, the camera's view drawn) under --out.
"""

import argparse
import json
import pathlib

import numpy as np

from jaxnav import models, transforms as tf
from jaxnav.data.episodes import episode_ids
from jaxnav.figures import plt, save_figure
from jaxnav.render.camera import Camera
from jaxnav.reporting import device_name, print_table
from jaxnav.rollout import flights, policies
from jaxnav.sim.env import Env
from jaxnav.training import checkpoint

LAGS_S = (1.0, 0.5)   # how long before the strike the bird is looked at


def record(env):
  """The per-step state the strikes are read from: the birds, the drone's heading, the camera."""
  def fields(state):
    return dict(birds=state.birds.pos, bird_radius=state.birds.radius,
                yaw=tf.quat_yaw(state.data.qpos[3:7]),
                cam_pos=state.data.cam_xpos[env.camera_id],
                cam_mat=state.data.cam_xmat[env.camera_id].reshape(3, 3))
  return fields


def in_view(cfg, cam_pos, cam_mat, pos, radius):
  """Whether a sphere at pos (3,) of `radius` meets the depth camera's frustum (NumPy)."""
  v = (pos - cam_pos) @ cam_mat                   # camera frame, looking along -z
  depth = -v[2]
  tan_y = np.tan(np.radians(cfg.camera.fovy_deg) / 2)
  tan_x = tan_y * cfg.camera.width / cfg.camera.height
  return bool(depth + radius > 0 and np.linalg.norm(v) - radius < cfg.camera.max_range_m
              and abs(v[0]) - radius * np.sqrt(1 + tan_x ** 2) <= depth * tan_x
              and abs(v[1]) - radius * np.sqrt(1 + tan_y ** 2) <= depth * tan_y)


def strikes(cfg, flown: dict, names) -> list[dict]:
  """One dict per bird strike of the flights `flown` (`make_flight_fn`'s outputs plus
  `record`'s): the strike's episode index and step, and per lag where the bird was."""
  first = flights.outcomes(flown)
  steps = np.argmax(flown["collision"], axis=1)
  out = []
  for i in np.flatnonzero(first["bird_collision"]):
    t = int(steps[i])
    gap = (np.linalg.norm(flown["birds"][i, t] - flown["pos"][i, t], axis=-1)
           - flown["bird_radius"][i, t])
    b = int(np.argmin(gap))                      # the bird that hit
    row = dict(episode=int(i), step=t, action=names[int(flown["action"][i, t])])
    for lag in LAGS_S:
      s = max(t - int(round(lag / cfg.sim.control_dt_s)), 0)
      rel = flown["birds"][i, s, b] - flown["pos"][i, s]
      yaw = float(flown["yaw"][i, s])
      ahead = np.cos(yaw) * rel[0] + np.sin(yaw) * rel[1]
      left = -np.sin(yaw) * rel[0] + np.cos(yaw) * rel[1]
      row[f"{lag:g}s"] = dict(ahead_m=float(ahead), left_m=float(left), up_m=float(rel[2]),
                              range_m=float(np.linalg.norm(rel)),
                              bearing_deg=float(np.degrees(np.arctan2(left, ahead))),
                              seen=in_view(cfg, flown["cam_pos"][i, s], flown["cam_mat"][i, s],
                                           flown["birds"][i, s, b], flown["bird_radius"][i, s, b]),
                              action=names[int(flown["action"][i, s])])
    out.append(row)
  return out


def summarise(pilot: str, episodes: int, hits: list[dict]) -> dict:
  n = max(len(hits), 1)
  share = lambda test: round(sum(map(test, hits)) / n, 3)   # noqa: E731
  at_hit = {}
  for h in hits:
    at_hit[h["action"]] = at_hit.get(h["action"], 0) + 1
  return dict(pilot=pilot, episodes=episodes, strikes=len(hits),
              seen_1s=share(lambda h: h["1s"]["seen"]), seen_05s=share(lambda h: h["0.5s"]["seen"]),
              forward_05s=share(lambda h: h["0.5s"]["action"] == "forward"),
              ahead_05s=share(lambda h: abs(h["0.5s"]["bearing_deg"]) < 45),
              at_strike=", ".join(f"{k} {v}" for k, v in sorted(at_hit.items(),
                                                                key=lambda kv: -kv[1])))


def plot(path, cfg, found: dict) -> None:
  fig, axes = plt.subplots(1, len(found), figsize=(3.2 * len(found), 3.6), squeeze=False)
  aspect = cfg.camera.width / cfg.camera.height
  half = np.arctan(np.tan(np.radians(cfg.camera.fovy_deg) / 2) * aspect)   # horizontal
  for ax, (pilot, hits) in zip(axes[0], found.items()):
    for side in (-1, 1):
      ax.plot([0, side * 6 * np.sin(half)], [0, 6 * np.cos(half)], color="0.6", lw=0.8)
    for lag, colour in zip(LAGS_S, ("tab:blue", "tab:red")):
      xs = [-h[f"{lag:g}s"]["left_m"] for h in hits]
      ys = [h[f"{lag:g}s"]["ahead_m"] for h in hits]
      ax.scatter(xs, ys, s=12, color=colour, label=f"{lag:g} s before")
    ax.scatter([0], [0], marker="^", color="k")
    ax.set(title=f"{pilot} ({len(hits)} strikes)", xlim=(-7, 7), ylim=(-7, 7), aspect="equal",
           xlabel="right (m)")
  axes[0][0].set_ylabel("ahead (m)")
  axes[0][0].legend(fontsize=7, loc="lower left")
  fig.suptitle("where the bird that struck was, from the drone's heading (grey: the camera's view)",
               fontsize=9)
  save_figure(fig, path)


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--workdir", required=True, help="runs, comma-separated")
  parser.add_argument("--split", default="tune")
  parser.add_argument("--episodes", type=int, default=200)
  parser.add_argument("--rules_prior", type=float, default=None,
                      help="the model over the rules at this weight (default: each run's own)")
  parser.add_argument("--out", default="runs/bird_strikes")
  args = parser.parse_args()
  out = pathlib.Path(args.out)
  out.mkdir(parents=True, exist_ok=True)
  found, rows, cfg = {}, [], None
  for k, wd in enumerate(args.workdir.split(",")):
    model, params, run_cfg, _ = checkpoint.load_model(wd, "best")
    ids = episode_ids(run_cfg, args.split, args.episodes)
    worlds = min(run_cfg.data.worlds_per_batch, ids.size)
    env = Env(run_cfg)
    camera = Camera(env)
    def fly(policy, desc, env=env, ids=ids, worlds=worlds):
      return flights.fly(env, ids, [0.0], worlds, policy=policy, desc=desc, record=record(env))[0]
    pilots = {"model": None}
    weight = run_cfg.dagger.rules_prior if args.rules_prior is None else args.rules_prior
    if weight > 0:
      pilots["model+rules"] = policies.rules_prior(weight)
    for name, prior in pilots.items():
      policy = policies.learned_policy(model, params, run_cfg.train.seq_len, camera, prior)
      found[f"{name} {k}"] = strikes(run_cfg, fly(policy, f"{name} of {wd}"), env.action_names)
    if cfg is None:     # the rules and the expert fly the first run's scenes once
      cfg = run_cfg
      remember = models.memory_spec(model.spec)
      found["rules"] = strikes(cfg, fly(policies.rules_policy(camera, remember), "rules"),
                               env.action_names)
      found["expert"] = strikes(cfg, fly(policies.EXPERT, "expert"), env.action_names)
  rows = [summarise(p, int(ids.size), h) for p, h in found.items()]
  print(f"device: {device_name()}; {ids.size} '{args.split}' episodes; runs {args.workdir}; "
        f"seen: the bird met the camera's view; forward / ahead: flown forward / the bird within "
        f"45 degrees of the heading, 0.5 s before the strike")
  print_table(rows)
  (out / "bird_strikes.json").write_text(json.dumps(
      dict(split=args.split, runs=args.workdir.split(","), episode_ids=ids.tolist(), rows=rows,
           strikes=found), indent=1))
  plot(out / "bird_strikes.png", cfg, found)
  print(f"wrote {out / 'bird_strikes.json'} and {out / 'bird_strikes.png'}")


if __name__ == "__main__":
  main()
