"""The pilot expert on hand-built situations: each manoeuvre where it must happen."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import hovering, init_world, spheres, tiny_config
from jaxnav import expert
from jaxnav.sim import config as sim_config
from jaxnav.sim.env import Env


@pytest.fixture(scope="module")
def pilot():
  return _pilot(tiny_config())


@pytest.fixture(scope="module")
def escaping_pilot():
  cfg = tiny_config()
  cfg.expert.escape_by_room = True
  return _pilot(cfg)


def _pilot(cfg):
  cfg.expert.policy = "pilot"
  cfg.expert.nearest = (16, 6, 6, 6)     # the hand-built walls below are up to 12 spheres
  env = Env(cfg)
  _, model, state, _ = init_world(env)
  names = sim_config.action_names(cfg.sim)

  @jax.jit
  def act(obstacles, victim, bird, prev_action):
    """The pilot's action for a drone at (0, 0, 2) facing +x, hovering."""
    data = hovering(env, model, state.data, (0.0, 0.0, 2.0))
    n = state.birds.pos.shape[0]
    birds = state.birds.replace(pos=jnp.broadcast_to(bird[:3], (n, 3)),
                                heading=jnp.full((n,), jnp.arctan2(bird[4], bird[3])),
                                speed=jnp.full((n,), jnp.linalg.norm(bird[3:5])),
                                climb=jnp.full((n,), bird[5]), radius=jnp.full((n,), 0.2))
    s = state.replace(data=data, yaw_ref=jnp.float32(0.0), obstacles=obstacles, birds=birds,
                      victims=jnp.broadcast_to(victim, state.victims.shape),
                      victim_index=jnp.int32(0), prev_action=jnp.int32(prev_action))
    return expert.act(env, expert.prepare(env, s))       # the map of this hand-built scene

  far = spheres([[500.0, 500.0, 2.0]], 0.3)
  no_bird = jnp.array([900.0, 0.0, 2.0, 0.0, 0.0, 0.0])
  return lambda obstacles=far, victim=(15.0, 0.0, 0.0), bird=no_bird, prev=-1: names[int(
      act(obstacles, jnp.asarray(victim, jnp.float32), jnp.asarray(bird, jnp.float32), prev))]


def test_pilot_turns_climbs_and_cruises(pilot):
  assert pilot() == "forward"                                   # victim ahead, 2 m below: at height
  assert pilot(victim=(0.0, 15.0, 0.0)) == "yaw_left"
  assert pilot(victim=(10.0, -5.0, 0.0)) == "yaw_right"          # 27 deg > turn_enter_deg
  assert pilot(victim=(15.0, -2.0, 0.0)) == "forward"            # 7.6 deg: inside the band ...
  assert pilot(victim=(15.0, -2.0, 0.0), prev=8) == "yaw_right"  # ... unless already turning
  assert pilot(victim=(15.0, 0.0, 1.5)) == "up"                  # inspection height 3.5 m
  assert pilot(victim=(15.0, 0.0, -1.0)) == "down"


def test_pilot_avoids_scenery_and_birds(pilot):
  # a trunk 2.5 m ahead, a little to the right: the nearest gap is on the left
  assert pilot(spheres([[2.5, -0.3, 2.0]], 0.4)) == "left"
  assert pilot(spheres([[2.5, 0.3, 2.0]], 0.4)) == "right"
  # a wall of spheres on the left: go right even though the gap there is further
  wall = [[2.5, y, 2.0] for y in (-0.6, 0.0, 0.6, 1.2, 1.8, 2.4, 3.0, 3.6, 4.2, 4.8, 5.4)]
  assert pilot(spheres(wall, 0.4)) == "right"
  # something right in front: back off
  assert pilot(spheres([[1.2, 0.0, 2.0]], 0.3)) == "backward"
  # a bird about to cross the path from the left: wait for it
  assert pilot(bird=(1.5, 2.0, 2.0, 0.0, -4.0, 0.0)) == "hover"
  assert pilot(bird=(1.5, -2.0, 2.0, 0.0, -4.0, 0.0)) == "forward"   # flying away
  # just past the path, flying away, but within expert.bird_resume_m of the forward rollout:
  # a wait goes on (hysteresis), forward flight is not interrupted for it
  hover = sim_config.action_names(tiny_config().sim).index("hover")
  passed = (1.5, -0.9, 2.0, 0.0, -4.0, 0.0)
  assert pilot(bird=passed) == "forward"
  assert pilot(bird=passed, prev=hover) == "hover"
  assert pilot(bird=(1.5, -3.0, 2.0, 0.0, -4.0, 0.0), prev=hover) == "forward"


def test_pilot_cornered_by_a_bird_makes_room(pilot, escaping_pilot):
  # a bird closing in head-on while the victim is behind: every action is predicted to hit
  # it; with expert.escape_by_room the pilot slides out of its path instead of going on
  # with the turn it wants
  for y, away in ((0.3, "right"), (-0.3, "left")):
    bird = (1.2, y, 2.0, -4.0, 0.0, 0.0)
    assert escaping_pilot(victim=(-15.0, 0.0, 0.0), bird=bird) == away
    assert pilot(victim=(-15.0, 0.0, 0.0), bird=bird) == "yaw_right"


def _wall(z, radius=0.8, x=3.0, half_width=5.5):
  """A wall of 12 overlapping spheres across the path, `x` m ahead, centred at height z
  (the fixture's expert considers the 16 nearest spheres)."""
  ys = jnp.arange(-half_width, half_width + 1e-6, 1.0)
  return spheres([[x, float(y), z] for y in ys], radius)


def test_pilot_detours_over_and_under(pilot):
  # hanging foliage across the whole path at 1.8-3.4 m: fly under it (no gap sideways)
  assert pilot(_wall(2.6)) == "down"
  # a rock wall up to 1.8 m: fly over it
  assert pilot(_wall(1.0)) == "up"


def test_pilot_follows_a_wall_and_gets_out_of_corners(pilot):
  names = sim_config.action_names(tiny_config().sim)
  trunk = spheres([[2.5, -0.3, 2.0]], 0.4)
  assert pilot(trunk) == "left"                                   # the nearest gap ...
  assert pilot(trunk, prev=names.index("right")) == "right"       # ... unless already going right
  # boxed in ahead, behind and on the left: backing off would hit, so slide right
  box = spheres([[1.0, 0.0, 2.0], [-1.0, 0.0, 2.0], [0.0, 1.0, 2.0]], 0.3)
  assert pilot(box) == "right"


def test_expert_memory_is_the_action_flown_or_its_own_choice():
  # a perturbation flew action 3 where the expert chose 5: "flown" remembers 3 (what the
  # model is given), "plan" remembers 5
  cfg = tiny_config()
  env = Env(cfg)
  _, _, state, _ = init_world(env)
  stepped = state.replace(prev_action=jnp.int32(3))           # what Env.step records
  assert int(expert.remember(env, stepped, jnp.int32(5)).prev_action) == 3
  cfg.expert.memory = "plan"
  assert int(expert.remember(Env(cfg), stepped, jnp.int32(5)).prev_action) == 5


def test_benchmark_outcomes_count_victims_not_steps_at_them():
  from jaxnav.rollout import flights as bench
  reached = np.array([[0, 1, 0, 0, 1, 1, 1],       # two victims, then it stays at the last
                      [0, 0, 0, 0, 0, 0, 0]], bool)
  collision = np.array([[0, 0, 0, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0, 0]], bool)
  o = bench.outcomes(dict(reached=reached, collision=collision, bird_collision=collision))
  np.testing.assert_array_equal(o["victims"], [2, 0])
  np.testing.assert_array_equal(o["success"], [True, False])
  np.testing.assert_array_equal(o["bird_collision"], [False, True])
  np.testing.assert_array_equal(o["first_reach_step"], [1, -1])


def test_benchmark_failures_name_the_episodes():
  from jaxnav.rollout import flights as bench
  reached = np.array([[0, 1, 1], [0, 0, 0], [0, 0, 0], [0, 0, 0]], bool)
  collision = np.array([[0, 0, 0], [0, 0, 0], [0, 1, 0], [1, 0, 0]], bool)
  bird = np.array([[0, 0, 0], [0, 0, 0], [0, 1, 0], [0, 0, 0]], bool)
  out = bench.failures(dict(reached=reached, collision=collision, bird_collision=bird), [7, 9, 11, 13])
  assert out == dict(timeout=[9], bird_collision=[11], scenery_collision=[13])


def test_scenery_collisions_are_counted_by_the_action_flown_into_them():
  from jaxnav.rollout import flights as bench
  collision = np.array([[0, 0, 1], [0, 1, 1], [0, 1, 0], [0, 0, 0], [1, 0, 0]], bool)
  bird = np.array([[0, 0, 0], [0, 0, 0], [0, 1, 0], [0, 0, 0], [0, 0, 0]], bool)
  action = np.array([[2, 2, 4], [2, 0, 1], [3, 4, 4], [4, 4, 4], [4, 1, 1]], np.int32)
  reached = np.zeros_like(collision)
  counts = bench.crash_actions(dict(reached=reached, collision=collision, bird_collision=bird,
                                    action=action), ["a", "b", "c", "d", "e"])
  # episode 1 counts the step it first hit (action 0), the bird (episode 2) and the
  # collision-free episode 3 count nothing
  assert counts == dict(a=1, b=0, c=0, d=0, e=2)
