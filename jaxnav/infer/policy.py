"""A trained model as a flight policy: each control step renders the camera, streams the frame
through the model and flies the action it predicts (closed loop; the paper never flew its model).

The policy sees exactly what the dataset stores, computed the same way: the depth frame as
uint16 millimetres normalised by `normalize_depth`, the victim vector, the drone's odometry
(`Env.odometry`) and the action it flew last (its own previous prediction: nobody else
flies this drone). Its memory is the
streaming state of `jaxnav.infer.streaming`, so the first T-1 steps use a window padded
with the first frame, as `predict` does.
"""

from __future__ import annotations

import flax
import jax
import jax.numpy as jnp

from jaxnav import models
from jaxnav.data import rollout
from jaxnav.infer import streaming
from jaxnav.render import raycast


@flax.struct.dataclass
class Memory:
  stream: streaming.StreamState   # batch 1: the cached features of the last T frames
  flown: jax.Array                # () int32, the action predicted (and flown) last; -1 at first


def learned_policy(model, params, seq_len: int, max_range_m: float) -> rollout.Policy:
  """A `rollout.Policy` flying `model` (a `DroneActionNet`) with `params`; greedy (argmax).

  Flights with executed-action noise replace the action after the policy chose it, and the
  policy still remembers its own choice; fly it with noise 0 to score it.
  """
  step = streaming.make_step(model, "stream")

  def init(env, mj_model, state):
    cam = env.camera
    return Memory(stream=streaming.init_state(model, params, "stream", seq_len, cam.height,
                                              cam.width, batch=1),
                  flown=jnp.int32(-1))

  def act(memory, env, mj_model, state):
    obs = env.observe(mj_model, state)
    frame = models.normalize_depth(raycast.depth_to_mm(obs.depth_m), max_range_m)
    stream, logits = step(params, memory.stream, frame[None, :, :, None], obs.victim[None],
                          memory.flown[None], env.odometry(state)[None])
    action = jnp.argmax(logits[0]).astype(jnp.int32)
    return Memory(stream=stream, flown=action), action

  return rollout.Policy(init=init, act=act)
