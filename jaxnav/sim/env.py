"""The drone environment: batched worlds as one MJX model with per-world geometry.

`Env` is built once on the host from a config. Its pure functions are vmapped over
worlds with `in_axes` naming the model fields that vary per world, the way MuJoCo
Playground randomises domains:

    models, in_axes = env.batched_model(scenes)
    states = jax.vmap(env.reset, in_axes=(in_axes, 0))(models, scenes)
    states = jax.vmap(env.step, in_axes=(in_axes, 0, 0))(models, states, actions)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from jaxnav import schema
from jaxnav import transforms as tf
from jaxnav.numerics import full_precision
from jaxnav.scene import layout as L
from jaxnav.scene.config import SCENE
from jaxnav.scene.geometry import GeomGroups, Primitives
from jaxnav.scene.randomize import SceneParams, sample_scene
from jaxnav.sim import birds as B
from jaxnav.sim import collision, control, mjcf
from jaxnav.sim.config import SIM, action_names, action_table


@struct.dataclass
class EnvState:
  data: mjx.Data
  yaw_ref: jnp.ndarray        # () heading held by the controller, rad
  birds: B.Birds
  obstacles: Primitives       # static obstacles of this world (collision and expert)
  victims: jnp.ndarray        # (V, 3)
  victim_index: jnp.ndarray   # () int32, the victim being searched for
  key: jax.Array              # bird noise
  alive: jnp.ndarray          # () bool, False after the first collision
  collided: jnp.ndarray       # () bool, a collision happened during the last step
  reached: jnp.ndarray        # () bool, a victim was reached during the last step
  num_reached: jnp.ndarray    # () int32
  step: jnp.ndarray           # () int32 control steps taken
  prev_action: jnp.ndarray    # () int32 action flown in the last step (-1 before the first;
                              # the expert's own last choice with expert.memory = "plan")
  route: jnp.ndarray          # (V, G, G) the expert's cost-to-go maps (expert/route.py); (V, 0, 0) until it plans


class Env:
  """Host-side description of the batched simulator. Its methods are pure and jit-able."""

  def __init__(self, cfg):
    schema.validate(cfg, (SCENE, SIM))
    self.cfg = cfg
    self.layout = L.SceneLayout.from_config(cfg.scene)
    self.mj_model = mujoco.MjModel.from_xml_string(mjcf.build_mjcf(self.layout, cfg))
    # this process's first device (MJX's default is jax.devices()[0]: process 0's in a job)
    self.model = mjx.put_model(self.mj_model, device=jax.local_devices()[0])
    m = self.mj_model
    name = lambda kind, n: mujoco.mj_name2id(m, kind, n)
    first = name(mujoco.mjtObj.mjOBJ_GEOM, f"{self.layout.counts[0][0]}_0")
    self.obstacle_geoms = np.arange(first, first + self.layout.num_static)
    self.bird_geoms = np.array([name(mujoco.mjtObj.mjOBJ_GEOM, f"bird_{i}")
                                for i in range(self.layout.num_birds)], np.int64)
    self.victim_geom = name(mujoco.mjtObj.mjOBJ_GEOM, "victim")
    ground = name(mujoco.mjtObj.mjOBJ_GEOM, "ground")
    self.drone_body = name(mujoco.mjtObj.mjOBJ_BODY, "drone")
    self.camera_id = name(mujoco.mjtObj.mjOBJ_CAMERA, "depth")
    self.ground_geom = ground
    self.obstacle_groups = GeomGroups.from_model(m, np.concatenate([[ground], self.obstacle_geoms]))
    self.control = control.ControlParams.from_config(cfg.sim)
    self.actions = jnp.asarray(action_table(cfg.sim))
    self.action_names = action_names(cfg.sim)
    self.substeps = int(round(cfg.sim.control_dt_s / cfg.sim.physics_dt_s))
    self.dt = float(cfg.sim.physics_dt_s)
    victim_body = m.geom_bodyid[self.victim_geom]
    self.victim_mocap = int(m.body_mocapid[victim_body])
    self.bird_mocap = np.array([m.body_mocapid[m.geom_bodyid[g]] for g in self.bird_geoms], np.int64)

  # ----------------------------------------------------------------- worlds

  @full_precision
  def sample_scene(self, key: jax.Array) -> SceneParams:
    return sample_scene(key, self.layout, self.cfg.scene, self.cfg.sim)

  def _geom_sizes(self, scene: SceneParams) -> jnp.ndarray:
    """Sizes of the randomised geoms: static obstacles, then birds (spheres)."""
    birds = jnp.zeros(scene.bird_radius.shape + (3,)).at[..., 0].set(scene.bird_radius)
    return jnp.concatenate([scene.geom_size, birds], axis=-2)

  def world_model(self, scene: SceneParams) -> mjx.Model:
    """The MJX model of one world: the shared model with this world's geometry."""
    ids = self.obstacle_geoms
    sized = np.concatenate([ids, self.bird_geoms])
    return self.model.tree_replace({
        "geom_pos": self.model.geom_pos.at[ids].set(scene.geom_pos),
        "geom_quat": self.model.geom_quat.at[ids].set(scene.geom_quat),
        "geom_size": self.model.geom_size.at[sized].set(self._geom_sizes(scene)),
    })

  def model_in_axes(self):
    """vmap in_axes of a batched model: only the obstacle geometry varies per world."""
    in_axes = jax.tree.map(lambda _: None, self.model)
    return in_axes.tree_replace({"geom_pos": 0, "geom_quat": 0, "geom_size": 0})

  def batched_model(self, scenes: SceneParams):
    """(batched mjx.Model, in_axes) for a batch of scenes: only the varying fields get a batch axis."""
    ids = self.obstacle_geoms
    num = scenes.geom_pos.shape[0]

    def per_world(field, values, where):
      base = jnp.broadcast_to(field, (num,) + field.shape)
      return base.at[:, where].set(values)

    sized = np.concatenate([ids, self.bird_geoms])
    models = self.model.tree_replace({
        "geom_pos": per_world(self.model.geom_pos, scenes.geom_pos, ids),
        "geom_quat": per_world(self.model.geom_quat, scenes.geom_quat, ids),
        "geom_size": per_world(self.model.geom_size, self._geom_sizes(scenes), sized),
    })
    return models, self.model_in_axes()

  # ------------------------------------------------------------------ state

  def _mocap(self, data: mjx.Data, birds: B.Birds, victim: jnp.ndarray) -> mjx.Data:
    mocap = data.mocap_pos.at[self.bird_mocap].set(birds.pos).at[self.victim_mocap].set(victim)
    return data.replace(mocap_pos=mocap)

  @staticmethod
  def _pose(model: mjx.Model, data: mjx.Data) -> mjx.Data:
    """Geom and camera poses for the current qpos and mocap (kinematics alone skips cameras)."""
    return mjx.camlight(model, mjx.kinematics(model, data))

  @full_precision
  def reset(self, model: mjx.Model, scene: SceneParams, key: jax.Array) -> EnvState:
    """Initial state of one world: drone hovering at the start, facing a random heading."""
    data = mjx.make_data(model)
    quat = tf.quat_from_axis_angle(jnp.array([0.0, 0.0, 1.0]), scene.start_yaw)
    data = data.replace(qpos=data.qpos.at[:3].set(scene.start_pos).at[3:7].set(quat))
    birds = B.init(scene.bird_pos, scene.bird_heading, scene.bird_speed, scene.bird_radius)
    data = self._pose(model, self._mocap(data, birds, scene.victims[0]))
    obstacles = self.obstacle_groups.gather(data.geom_xpos, data.geom_xmat, model.geom_size)
    f = jnp.array(False)
    return EnvState(data=data, yaw_ref=scene.start_yaw, birds=birds, obstacles=obstacles,
                    victims=scene.victims, victim_index=jnp.int32(0), key=key, alive=jnp.array(True),
                    collided=f, reached=f, num_reached=jnp.int32(0), step=jnp.int32(0),
                    prev_action=jnp.int32(-1), route=jnp.zeros((scene.victims.shape[0], 0, 0)))

  def goal(self, state: EnvState) -> jnp.ndarray:
    """The point above the current victim that the drone must reach."""
    v = state.victims[state.victim_index]
    return v + jnp.array([0.0, 0.0, self.cfg.sim.goal_height_m])

  def clearance(self, state: EnvState, pos: jnp.ndarray) -> jnp.ndarray:
    """Signed distance (m) from the drone's collision sphere at pos to obstacles and birds."""
    static = collision.obstacle_clearance(state.obstacles, pos[None])[0]
    return jnp.minimum(static - self.cfg.sim.collision_radius_m, self.bird_clearance(state, pos))

  def bird_clearance(self, state: EnvState, pos: jnp.ndarray) -> jnp.ndarray:
    """Signed distance (m) from the drone's collision sphere at pos to the nearest bird."""
    b = state.birds
    return collision.sphere_distance(pos[None], b.pos, b.radius)[0] - self.cfg.sim.collision_radius_m

  @full_precision
  def step(self, model: mjx.Model, state: EnvState, action: jnp.ndarray) -> EnvState:
    """One control step: `substeps` physics steps under the action's command."""
    command = self.actions[action]
    key, sub = jax.random.split(state.key)
    noise = B.noise_for_steps(sub, self.substeps, self.layout.num_birds)
    victim = state.victims[state.victim_index]

    def physics(carry, bird_noise):
      data, yaw_ref, birds, hit = carry
      rotors = control.rotor_thrusts(self.control, data.qpos[3:7], data.qvel[:3], data.qvel[3:6],
                                     yaw_ref, command)
      birds = B.step(birds, bird_noise, self.dt, self.cfg.scene)
      data = mjx.step(model, self._mocap(data.replace(ctrl=rotors), birds, victim))
      yaw_ref = tf.wrap_angle(yaw_ref + command[3] * self.dt)
      hit = hit | (self.clearance(state.replace(birds=birds), data.qpos[:3]) < 0.0)
      return (data, yaw_ref, birds, hit), None

    (data, yaw_ref, birds, hit), _ = jax.lax.scan(
        physics, (state.data, state.yaw_ref, state.birds, jnp.array(False)), noise)
    pos = data.qpos[:3]
    reached = jnp.linalg.norm(pos - self.goal(state)) < self.cfg.sim.goal_radius_m
    last = self.layout.num_victims - 1
    index = jnp.where(reached, jnp.minimum(state.victim_index + 1, last), state.victim_index)
    data = self._pose(model, self._mocap(data, birds, state.victims[index]))
    return state.replace(
        data=data, yaw_ref=yaw_ref, birds=birds, victim_index=index, key=key,
        alive=state.alive & ~hit, collided=hit & state.alive, reached=reached & state.alive,
        num_reached=state.num_reached + (reached & state.alive).astype(jnp.int32),
        step=state.step + 1, prev_action=jnp.asarray(action, jnp.int32))

  # ------------------------------------------------------------ the drone's own senses

  def victim_vector(self, state: EnvState) -> jnp.ndarray:
    """Eq. 1 of the paper plus direction: the drone->victim vector and its length.

    The vector is in the heading frame (x forward, y left, z up; yaw only, levelled by
    gravity, as an IMU-aided radar reports it), not the tilted body frame: at 15 m a 13
    degree pitch, which every acceleration causes, moves a body-frame dz by 3.4 m.
    """
    yaw = tf.quat_yaw(state.data.qpos[3:7])
    delta = state.victims[state.victim_index] - state.data.qpos[:3]
    return jnp.concatenate([tf.rot_z(yaw).T @ delta, jnp.linalg.norm(delta)[None]])

  def odometry(self, state: EnvState) -> jnp.ndarray:
    """(6,) velocity (m/s) and angular velocity (rad/s) in the heading frame: a real drone's
    state estimate (`tf.heading_odometry`), the same as `dataset.odometry` of a stored frame."""
    data = state.data
    return tf.heading_odometry(data.qpos[3:7], data.qvel[:3], data.qvel[3:6])
