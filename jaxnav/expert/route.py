"""The privileged expert's memory of the site: a cost-to-go map to every victim.

A reactive pilot that aims at the victim falls into loops in clutter: blocked ahead, it
detours to the nearest gap, flies on, meets the next wall, detours back toward where it
came from, and so on until the episode times out (experiments/results.md, "The expert").
Every planner with a global map avoids that; the expert is privileged, so it may have
one. At reset it computes, once per victim, the shortest-path length from every cell of
a grid over the site to the point above that victim:

- a cell is blocked where the drone sphere at the goal's height keeps less than
  `expert.route_margin_m` of clearance to the scenery (birds move: the pilot's rollouts
  handle them);
- path lengths are relaxed over a 16-neighbour stencil (steps to the 8 neighbours and the
  8 knight moves, a metric within 3% of the Euclidean one) until nothing changes.

`waypoint` turns the map into where to aim: it walks the route down the map from the
drone and returns the farthest point of it still in a straight line of sight on the map
(string pulling). In the open that is the victim itself, so the pilot aims exactly as
before; behind an obstacle it is the corner the route turns around, a direction the
camera shows as open space.

Off by default (`expert.route_cell_m = 0`): the pilot flies better with it (93.9% against
85.6% of 180 default episodes) but its turns toward the corners of routes are harder to
learn from the frames (CPU default val macro-F1 0.724 against 0.798; results.md, "The
expert", an expert with a map). `plan` runs once per episode, a block of worlds at a time
(`expert.prepare_batch`): its clearance of every cell to every primitive is large.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.sim import collision

BIG = 1e4                      # the cost-to-go of a blocked or unreachable cell (m)
_CHUNK = 4096                  # points per clearance evaluation of one world
_PATH_STEPS = 48               # cells walked down the map per waypoint search
_SIGHT_SAMPLES = 64            # samples of each line-of-sight test (0.6 m apart at 40 m)


def enabled(cfg) -> bool:
  return cfg.expert.policy == "pilot" and cfg.expert.route_cell_m > 0


def grid(cfg) -> tuple[float, float, int]:
  """(origin, cell, size): cell (i, j) has centre (origin + i cell, origin + j cell) in x, y."""
  cell = float(cfg.expert.route_cell_m)
  half = cfg.scene.area_m / 2 + 2.0          # the drone may leave the site by a little
  size = int(np.ceil(2 * half / cell)) + 1
  return -half, cell, size


def _stencil() -> np.ndarray:
  """(16, 2) cell offsets: the 8 neighbours and the 8 knight moves."""
  return np.array([(di, dj) for di in range(-2, 3) for dj in range(-2, 3)
                   if 0 < abs(di) + abs(dj) <= 3 and abs(abs(di) - abs(dj)) <= 1])


def cost_to_go(free: jnp.ndarray, goal_ij: jnp.ndarray, cell: float) -> jnp.ndarray:
  """(G, G) shortest-path length (m) over the free cells to the goal at fractional cell
  coordinates `goal_ij` (2,); BIG where blocked or unreachable."""
  size = free.shape[0]
  ii, jj = jnp.meshgrid(jnp.arange(size), jnp.arange(size), indexing="ij")
  near = jnp.hypot(ii - goal_ij[0], jj - goal_ij[1]) * cell
  start = jnp.where(free & (near <= 1.5 * cell), near, BIG)
  moves = _stencil()
  step = cell * np.hypot(moves[:, 0], moves[:, 1])

  def relax(d):
    padded = jnp.pad(d, 2, constant_values=BIG)
    best = d
    for (di, dj), c in zip(moves, step):
      best = jnp.minimum(best, padded[2 + di:2 + di + size, 2 + dj:2 + dj + size] + c)
    return jnp.where(free, jnp.minimum(best, BIG), BIG)

  def body(carry):
    d, _, it = carry
    new = relax(d)
    return new, jnp.any(new < d), it + 1

  return jax.lax.while_loop(lambda c: c[1] & (c[2] < 4 * size), body,
                            (start, jnp.array(True), jnp.int32(0)))[0]


def plan(cfg, obstacles, victims: jnp.ndarray) -> jnp.ndarray:
  """(V, G, G) cost-to-go map of one world (its static `obstacles`) to the goal above each
  of its victims (V, 3)."""
  origin, cell, size = grid(cfg)
  axis = origin + cell * jnp.arange(size)
  goals = victims + jnp.array([0.0, 0.0, cfg.sim.goal_height_m])                  # (V, 3)
  num = goals.shape[0]
  xy = jnp.stack(jnp.meshgrid(axis, axis, indexing="ij"), -1)                     # (G, G, 2)
  z = jnp.broadcast_to(goals[:, None, None, 2:], (num, size, size, 1))
  pts = jnp.concatenate([jnp.broadcast_to(xy, (num, size, size, 2)), z], -1).reshape(-1, 3)
  pad = (-pts.shape[0]) % _CHUNK
  chunks = jnp.pad(pts, ((0, pad), (0, 0))).reshape(-1, _CHUNK, 3)
  clear = jax.lax.map(lambda p: collision.obstacle_clearance(obstacles, p), chunks)
  clear = clear.reshape(-1)[:pts.shape[0]].reshape(num, size, size)
  free = clear - cfg.sim.collision_radius_m >= cfg.expert.route_margin_m
  goal_ij = (goals[:, :2] - origin) / cell
  return jax.vmap(lambda f, g: cost_to_go(f, g, cell))(free, goal_ij)


def _cell(cfg, xy: jnp.ndarray) -> jnp.ndarray:
  origin, cell, size = grid(cfg)
  return jnp.clip(jnp.round((xy - origin) / cell).astype(jnp.int32), 0, size - 1)


def waypoint(env, state) -> tuple[jnp.ndarray, jnp.ndarray]:
  """(xy (2,) to aim at, found): the farthest point of the map's route from the drone that
  is in a straight line of sight over free cells; found is False where the map has no
  route from here (the pilot then aims at the victim)."""
  cfg = env.cfg
  origin, cell, size = grid(cfg)
  field = state.route[state.victim_index]
  moves = jnp.asarray(_stencil())
  pos = state.data.qpos[:2]
  goal = state.victims[state.victim_index, :2]

  def descend(ij, _):
    nxt = jnp.clip(ij + moves, 0, size - 1)
    cost = field[nxt[:, 0], nxt[:, 1]]
    best = jnp.argmin(cost)
    ij = jnp.where(cost[best] < field[ij[0], ij[1]], nxt[best], ij)
    return ij, ij

  start = _cell(cfg, pos)
  _, path = jax.lax.scan(descend, start, None, length=_PATH_STEPS)              # (P, 2)
  points = origin + cell * path.astype(jnp.float32)
  at_goal = field[path[:, 0], path[:, 1]] <= 1.5 * cell
  points = jnp.where(at_goal[:, None], goal, points)           # the route ends at the victim
  s = jnp.linspace(0.0, 1.0, _SIGHT_SAMPLES)
  line = pos + s[None, :, None] * (points - pos)[:, None]                        # (P, S, 2)
  ij = _cell(cfg, line)
  blocked = field[ij[..., 0], ij[..., 1]] >= BIG / 2
  # the drone may start inside a blocked cell (beside a trunk): only a block after free counts
  crossing = jnp.any(~blocked[:, :-1] & blocked[:, 1:], axis=1)
  visible = ~crossing & ~blocked[:, -1]
  last = jnp.max(jnp.where(visible, jnp.arange(_PATH_STEPS), -1))
  target = points[jnp.maximum(last, 0)]
  found = (last >= 0) & (jnp.linalg.norm(target - pos) > cell)
  return target, found
