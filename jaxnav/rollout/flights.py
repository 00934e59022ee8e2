"""Batched closed-loop flights: many worlds flown by one policy, their outcomes, a table and a picture.

An episode succeeds when the drone reaches a victim and never collides in its
`data.steps_per_episode` steps. Failures are split into bird collisions, scenery collisions
and timeouts; `reached_first` counts a victim reached before any collision (a bird may still
hit the drone later, on its way to the next victim).

In a job of several processes (`jaxnav.distributed`) `fly` deals its batches of worlds
round-robin and gathers every flight on every process, in episode order: each world flies
in the same batch as in one process, so the flights are the same.
"""

from __future__ import annotations

import functools
import hashlib
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from jaxnav import distributed
from jaxnav.data import episodes, recorder, shards
from jaxnav.errors import DataError
from jaxnav.files import atomic_write
from jaxnav.figures import plt, save_figure
from jaxnav.render.camera import check_recording
from jaxnav.rollout.policies import EXPERT, Policy
from jaxnav.sim.env import Env


def make_flight_fn(env: Env, num_steps: int, policy: Policy = EXPERT, record=None):
  """(models, states, keys, noise_prob) -> per-step outcomes (W, num_steps) of flights
  without stored frames: one jitted program, which takes the policy's params as an argument.
  record: state -> a dict of more per-step arrays to return (e.g. where the birds are), of
  the state each step flies into; None: the outcomes alone.

  `policy` flies every world (the expert by default; `jaxnav.rollout.policies` has the
  rules and a trained model), with `noise_prob` of its actions replaced by random others (an
  argument, so every noise level runs the same compiled program). Nothing is rendered
  unless the policy sees with a camera, so scoring an expert is cheap; a policy's frames
  count the in-view geoms they dropped (`render_overflow`, (W, num_steps, 4); zeros for the
  expert), and the ring's views theirs (`ring_overflow`, zeros without a ring).
  """

  def one_world(params, model, state, key, noise_prob):
    def body(carry, _):
      state, memory, key = carry
      obs = None if policy.camera is None else policy.camera.observe(model, state)
      memory, chosen = policy.act(params, memory, env, model, state, obs)
      nxt, key, action = recorder.fly_step(env, model, state, key, chosen, noise_prob)
      bird_hit = nxt.collided & (env.bird_clearance(nxt, nxt.data.qpos[:3]) < 0.0)
      none = jnp.zeros(4, jnp.int32)
      out = dict(action=action, collision=nxt.collided, bird_collision=bird_hit,
                 reached=nxt.reached, pos=nxt.data.qpos[:3],
                 render_overflow=none if obs is None else obs.overflow,
                 ring_overflow=none if obs is None or obs.ring is None else obs.ring_overflow)
      return (nxt, memory, key), out | ({} if record is None else record(nxt))

    start = (state, policy.init(params, env, model, state), key)
    return jax.lax.scan(body, start, None, length=num_steps)[1]

  flights = jax.jit(jax.vmap(one_world, in_axes=(None, env.model_in_axes(), 0, 0, None)))
  return functools.partial(flights, policy.params)


def _arrivals(reached: np.ndarray) -> np.ndarray:
  """(W,) victims reached per episode: the steps where `reached` turns on. It stays on while
  the drone stays at the last victim (the victim index stops there), so a plain count of
  steps counted every step spent there."""
  before = np.concatenate([np.zeros_like(reached[:, :1]), reached[:, :-1]], axis=1)
  return (reached & ~before).sum(1)


def outcomes(flights: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
  """Per-episode outcome flags from `make_flight_fn` outputs (W, steps)."""
  collided = flights["collision"].any(1)
  reached = flights["reached"].any(1)
  first_hit = np.where(collided, flights["collision"].argmax(1), -1)
  bird = collided & flights["bird_collision"][np.arange(len(first_hit)), np.maximum(first_hit, 0)]
  first_reach = np.where(reached, flights["reached"].argmax(1), -1)
  return dict(success=reached & ~collided, bird_collision=bird, scenery_collision=collided & ~bird,
              timeout=~reached & ~collided, victims=_arrivals(flights["reached"]),
              first_reach_step=first_reach,
              reached_first=reached & (~collided | (first_reach < first_hit)))


def failures(flights: dict[str, np.ndarray], ids) -> dict[str, list[int]]:
  """The episode ids (`ids`, in the flights' order) of each kind of failure: the episodes to
  look at first (`python -m jaxnav.benchmark expert --episodes ...` re-flies a range)."""
  o = outcomes(flights)
  ids = np.asarray(ids)
  return {kind: ids[o[kind]].tolist() for kind in ("timeout", "bird_collision", "scenery_collision")}


def crash_actions(flights: dict[str, np.ndarray], names) -> dict[str, int]:
  """The scenery collisions counted by the action flown into them (the action of the step of
  the first collision), one count per action name in `names`: which way the pilot was
  moving when it hit something (a strafe or a backward step moves where a forward camera
  does not look)."""
  o = outcomes(flights)
  first = flights["collision"].argmax(1)
  flown = flights["action"][np.arange(first.size), first][o["scenery_collision"]]
  return {str(n): int(c) for n, c in zip(names, np.bincount(flown, minlength=len(names)))}


def fly(env: Env, ids, noises: list[float], worlds: int, progress: bool = True,
        policy: Policy = EXPERT, desc: str = "expert flights", clock: dict | None = None,
        record=None):
  """Flights of every episode at every noise level: one dict of (episodes, steps) arrays per
  level. ids: a count (ids 0..n-1) or the episode ids. Each batch of worlds is built once
  and flown at every level, by `policy` (the expert by default); record: more per-step
  arrays, as `make_flight_fn`'s.

  clock: a dict to fill with the flown steps and seconds, all batches and those after the
  first (which compiles): `steps_per_s` is the steady rate, compile excluded where there are
  two batches or more (in a job of several processes: every process's steps over the
  slowest one's seconds)."""
  ids = np.arange(ids) if np.ndim(ids) == 0 else np.asarray(ids)
  init = jax.jit(lambda ids: episodes.init_batch(env, env.cfg.seed, ids))
  flights = make_flight_fn(env, env.cfg.data.steps_per_episode, policy, record)
  starts = range(0, len(ids), worlds)
  mine = [starts[k] for k in distributed.owned(len(starts))]
  parts = [[] for _ in noises]
  times = []
  for start in tqdm(mine, disable=not progress, desc=desc, unit="batch"):
    t0 = time.perf_counter()
    batch = jnp.asarray(ids[start:start + worlds], jnp.int32)
    models, states, keys = init(batch)
    where = dict(start=np.asarray(states.data.qpos[:, :3]), victim=np.asarray(states.victims[:, 0]))
    for part, noise in zip(parts, noises):
      out = flights(models, states, keys, noise)
      part.append({k: np.asarray(v) for k, v in out.items()} | where)
    times.append((int(batch.size) * len(noises) * env.cfg.data.steps_per_episode,
                  time.perf_counter() - t0))
  if not mine:     # more processes than batches: none here, but the fields to gather
    parts = [[_no_flights(init, flights)] for _ in noises]
  levels = [{k: np.concatenate([p[k] for p in part]) for k in part[0]} for part in parts]
  steady = times[1:] or times
  tally = np.array([[sum(n for n, _ in times), sum(s for _, s in times),
                     sum(n for n, _ in steady), sum(s for _, s in steady)]], np.float64)
  if distributed.count() > 1:
    # rows come back by process (its batches in order); put them back in episode order
    order = np.concatenate([np.arange(starts[k], min(starts[k] + worlds, len(ids)))
                            for p in range(distributed.count())
                            for k in range(p, len(starts), distributed.count())])
    levels = [_in_order(distributed.gather(level, desc), order) for level in levels]
    tally = distributed.gather(dict(tally=tally), f"{desc}: clocks")["tally"]
  if clock is not None:
    clock.update(steps=int(tally[:, 0].sum()), seconds=float(tally[:, 1].max()),
                 steps_per_s=float(tally[:, 2].sum() / max(tally[:, 3].max(), 1e-9)))
  # a camera that dropped in-view geometry in too many frames fails the flights; a few warn
  check_recording(levels[0], env.cfg.camera,
                  f"the {desc} of episodes {ids[0]}-{ids[-1]}" if len(ids) else desc)
  return levels


def _in_order(rows: dict[str, np.ndarray], order: np.ndarray) -> dict[str, np.ndarray]:
  """rows[i] is episode order[i]: the rows in episode order."""
  out = {}
  for k, v in rows.items():
    out[k] = np.empty_like(v)
    out[k][order] = v
  return out


def _no_flights(init, flights) -> dict[str, np.ndarray]:
  """Zero flights with the fields, dtypes and trailing shapes `fly` gathers."""
  def one(ids):
    models, states, keys = init(ids)
    return dict(flights(models, states, keys, 0.0), start=states.data.qpos[:, :3],
                victim=states.victims[:, 0])
  shapes = jax.eval_shape(one, jax.ShapeDtypeStruct((1,), jnp.int32))
  return {k: np.zeros((0,) + v.shape[1:], v.dtype) for k, v in shapes.items()}


def summary(flights: dict, control_dt_s: float, **head) -> dict:
  """One table row of a batch of flights: `head` items first, then the outcome rates."""
  o = outcomes(flights)
  reach = o["first_reach_step"][o["first_reach_step"] >= 0]
  return dict(**head, episodes=len(o["success"]),
              success=round(float(o["success"].mean()), 3),
              reached_first=round(float(o["reached_first"].mean()), 3),
              timeout=round(float(o["timeout"].mean()), 3),
              bird_collision=round(float(o["bird_collision"].mean()), 3),
              scenery_collision=round(float(o["scenery_collision"].mean()), 3),
              victims=int(o["victims"].sum()),
              first_victim_s=round(float(reach.mean() * control_dt_s), 1) if reach.size else None)


def plot(path: pathlib.Path, rows: list[dict], labels: list[str], flights: dict, title: str,
         under: dict | None = None, caption: str = "") -> None:
  """Outcome bars of each row (labelled by `labels`) and the paths of up to 30 episodes of
  `flights` seen from above, coloured by outcome; `under` (other flights of the same
  episodes) is drawn beneath in thin grey."""
  fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.5))
  kinds = ["success", "timeout", "bird_collision", "scenery_collision"]
  colours = ["tab:green", "tab:orange", "tab:purple", "tab:red"]
  x = np.arange(len(rows))
  bottom = np.zeros(len(rows))
  for kind, colour in zip(kinds, colours):
    v = np.array([r[kind] for r in rows])
    a.bar(x, v, bottom=bottom, color=colour, label=kind.replace("_", " "))
    bottom += v
  a.set_xticks(x, labels)
  a.set_ylabel("fraction of episodes")
  a.set_ylim(0, 1)
  a.legend(loc="lower right", fontsize=8)
  a.set_title(title, fontsize=9)
  o = outcomes(flights)
  n = min(len(o["success"]), 30)
  for e in range(n):
    if under is not None:
      q = under["pos"][e] - under["start"][e]
      b.plot(q[:, 0], q[:, 1], color="0.6", lw=0.6, ls=":")
    colour = "tab:green" if o["success"][e] else ("tab:orange" if o["timeout"][e] else "tab:red")
    p = flights["pos"][e] - flights["start"][e]
    b.plot(p[:, 0], p[:, 1], color=colour, lw=0.8)
    v = flights["victim"][e] - flights["start"][e]
    b.plot(v[0], v[1], "x", color=colour, ms=4)
  b.set_aspect("equal")
  b.set_title(f"paths of {n} episodes{caption}\nfrom the start (0, 0); x: the first victim", fontsize=9)
  b.set_xlabel("x (m)")
  b.set_ylabel("y (m)")
  fig.tight_layout()
  save_figure(fig, path, dpi=110, tight=False)


FLIGHT_FIELDS = 2   # what a cached flight holds: 2 = with the frames' `overflow` counts


def cache_key(cfg, ids, camera) -> dict:
  """What the rules' and the expert's flights of episodes `ids` depend on: the seed, the
  scene, the drone, the camera (and its sensor), the expert and the episode length."""
  return dict(seed=cfg.seed, ids=np.asarray(ids).tolist(), fields=FLIGHT_FIELDS,
              steps=cfg.data.steps_per_episode,
              sensor=None if camera is None or camera.sensor is None else camera.sensor.to_dict(),
              **{s: cfg[s].to_dict() for s in ("scene", "sim", "camera", "expert")})


class FlightCache:
  """The rule-based pilot's and the expert's flights of a set of episodes, kept beside the
  dataset they fly (`DIR/dataset/flights/`): they depend only on the data config, the episode
  ids and the sensor (`key`), never on a trained model, so every run of that dataset reuses
  them. Each file is a verified shard; a damaged or missing one is flown again."""

  def __init__(self, folder: pathlib.Path, key: dict):
    self.folder = folder
    self.name = hashlib.sha256(json.dumps(key, sort_keys=True, default=list).encode()).hexdigest()[:16]

  def get(self, pilot: str, fly_them) -> dict:
    path = self.folder / f"{pilot}-{self.name}.npz"
    digest = self.folder / f"{pilot}-{self.name}.sha256"
    try:
      if path.is_file() and digest.is_file():
        return shards.read_npz(path, digest.read_text().strip())
    except DataError:
      pass                                                # flown again below
    out = fly_them()
    try:
      self.folder.mkdir(parents=True, exist_ok=True)
      atomic_write(digest, shards.write_npz(path, out).encode())
    except OSError:
      pass                                                # a read-only dataset: not kept
    return out
