"""The expert's map: cost-to-go against a NumPy Dijkstra, and where it aims around walls."""

import heapq

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import hovering, init_world, spheres, tiny_config
from jaxnav import expert
from jaxnav.data import episodes
from jaxnav.expert import route
from jaxnav.sim import config as sim_config
from jaxnav.sim.env import Env


def _dijkstra(free, goal_ij, cell):
  """Reference: heap Dijkstra over the same 16-neighbour stencil and the same start cells."""
  size = free.shape[0]
  dist = np.full(free.shape, route.BIG)
  heap = []
  for i in range(size):
    for j in range(size):
      d = np.hypot(i - goal_ij[0], j - goal_ij[1]) * cell
      if free[i, j] and d <= 1.5 * cell:
        dist[i, j] = d
        heap.append((d, i, j))
  heapq.heapify(heap)
  moves = [(di, dj) for di in range(-2, 3) for dj in range(-2, 3)
           if 0 < abs(di) + abs(dj) <= 3 and abs(abs(di) - abs(dj)) <= 1]
  while heap:
    d, i, j = heapq.heappop(heap)
    if d > dist[i, j]:
      continue
    for di, dj in moves:
      a, b = i + di, j + dj
      if 0 <= a < size and 0 <= b < size and free[a, b]:
        nd = d + cell * np.hypot(di, dj)
        if nd < dist[a, b]:
          dist[a, b] = nd
          heapq.heappush(heap, (nd, a, b))
  return dist


def test_cost_to_go_matches_dijkstra():
  rng = np.random.default_rng(0)
  free = rng.random((40, 40)) > 0.3
  goal = np.array([20.3, 17.6])
  free[20, 18] = True
  got = np.asarray(jax.jit(route.cost_to_go, static_argnums=2)(jnp.asarray(free), jnp.asarray(goal), 0.5))
  want = _dijkstra(free, goal, 0.5)
  assert np.sum(want < route.BIG) > 400                      # most of the grid is reachable
  np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)


def test_cost_to_go_in_the_open_is_nearly_euclidean():
  free = np.ones((61, 61), bool)
  got = np.asarray(route.cost_to_go(jnp.asarray(free), jnp.array([30.0, 30.0]), 1.0))
  ii, jj = np.meshgrid(np.arange(61), np.arange(61), indexing="ij")
  euclid = np.hypot(ii - 30, jj - 30)
  far = euclid > 10
  ratio = got[far] / euclid[far]
  assert ratio.min() >= 1.0 - 1e-6 and ratio.max() < 1.03


def _wall(y0, y1, x=4.0):
  """Spheres of 0.4 m along x = `x` from y0 to y1 at flight height: a hedge to fly around."""
  ys = np.arange(y0, y1 + 1e-6, 0.5)
  return spheres([[x, y, 3.0] for y in ys] + [[x, y, 2.0] for y in ys], 0.4)


@pytest.fixture(scope="module")
def world():
  cfg = tiny_config()
  cfg.expert.route_cell_m = 0.5
  cfg.expert.nearest = (48, 6, 6, 6)     # the hedges below are up to 42 spheres
  env = Env(cfg)
  _, model, state, _ = init_world(env)
  data = hovering(env, model, state.data, (0.0, 0.0, 3.0))
  far_birds = state.birds.replace(pos=jnp.full_like(state.birds.pos, 900.0))
  # the victim 11 m ahead, its goal point (2 m above it) at the drone's height
  victims = jnp.broadcast_to(jnp.array([11.0, 0.0, 1.0]), state.victims.shape)
  base = state.replace(data=data, yaw_ref=jnp.float32(0.0), birds=far_birds, victims=victims,
                       victim_index=jnp.int32(0), prev_action=jnp.int32(-1))

  @jax.jit
  def run(obstacles):
    s = expert.prepare(env, base.replace(obstacles=obstacles))
    aim, found = route.waypoint(env, s)
    return aim, found, expert.act(env, s)

  names = sim_config.action_names(cfg.sim)
  return lambda obstacles: (lambda a, f, act: (np.asarray(a), bool(f), names[int(act)]))(*run(obstacles))


def test_the_map_aims_at_the_victim_in_the_open(world):
  aim, found, action = world(spheres([[500.0, 500.0, 2.0]], 0.3))
  assert found
  np.testing.assert_allclose(aim, [11.0, 0.0], atol=1e-5)
  assert action == "forward"


@pytest.mark.parametrize("y0,y1,turn,side", [(-2.0, 8.0, "yaw_right", -1), (-8.0, 2.0, "yaw_left", 1)])
def test_the_map_aims_around_the_short_end_of_a_hedge(world, y0, y1, turn, side):
  aim, found, action = world(_wall(y0, y1))
  assert found
  # past the hedge's short end, in a straight line that keeps clear of it
  assert side * aim[1] > (abs(y0) if side < 0 else y1) and aim[0] <= 4.5
  s = np.linspace(0, 1, 200)[:, None]
  line = s * aim[None]
  hedge = np.arange(y0, y1 + 1e-6, 0.5)
  gap = np.min(np.hypot(line[:, None, 0] - 4.0, line[:, None, 1] - hedge[None]), axis=1) - 0.4
  assert gap.min() > 0.5
  assert action == turn                     # the reactive pilot would fly at the hedge


def test_batched_maps_equal_single_world_maps():
  cfg = tiny_config()
  cfg.expert.route_cell_m = 0.5
  env = Env(cfg)
  states = jax.jit(lambda e: episodes.init_batch(env, cfg.seed, e)[1])(jnp.arange(3))
  # in blocks of 2: one full block and the remainder
  blocks = jax.jit(lambda s: expert.prepare_batch(env, s, block=2).route)(states)
  state_of = jax.jit(lambda i: episodes.init_world(env, cfg.seed, i)[2])    # compiled once
  for e in range(3):
    one = state_of(jnp.int32(e))
    assert one.route.shape == (2,) + (route.grid(cfg)[2],) * 2
    np.testing.assert_allclose(np.asarray(states.route[e]), np.asarray(one.route), atol=1e-5)
    np.testing.assert_allclose(np.asarray(blocks[e]), np.asarray(one.route), atol=1e-5)
