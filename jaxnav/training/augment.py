"""Augmentation of training windows: the left-right mirror world, where the expert mirrors too."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.render import memory


# y -> -y: velocity (vx, -vy, vz); angular velocity, a pseudovector, (-wx, wy, -wz)
MIRROR_ODOMETRY = (1.0, -1.0, 1.0, -1.0, 1.0, -1.0)


def mirror_batch(key, depth, victim, prev_action, odometry, label, perm, prob: float,
                 per_action=None, clearance=None):
  """Each window, with probability prob, as seen in the left-right mirror world: frames
  flipped, the victim's dy negated, odometry mirrored, actions (label and the one flown
  last) mirrored by perm. per_action: a dict of (B, K) arrays with a value for each action
  (the teacher's scores, the bonus of the rules' action), mirrored too and returned sixth.
  clearance: (B, [T,] D) the clearance per heading (`render.memory`, `render.ring`), its
  headings mirrored, returned seventh (the sixth is then {} where per_action is None)."""
  flip = jax.random.uniform(key, label.shape) < prob
  perm = jnp.asarray(perm)
  depth = jnp.where(flip[:, None, None, None, None], depth[:, :, :, ::-1], depth)
  along = (-1,) + (1,) * (victim.ndim - 1)                             # victim (B, [T,] 4)
  victim = jnp.where(flip.reshape(along), victim * jnp.array([1.0, -1.0, 1.0, 1.0]), victim)
  prev_action = jnp.where(flip & (prev_action >= 0), perm[jnp.maximum(prev_action, 0)], prev_action)
  odometry = jnp.where(flip[:, None], odometry * jnp.array(MIRROR_ODOMETRY), odometry)
  out = depth, victim, prev_action, odometry, jnp.where(flip, perm[label], label)
  if per_action is None and clearance is None:
    return out
  out += ({k: jnp.where(flip[:, None], v[:, perm], v) for k, v in (per_action or {}).items()},)
  if clearance is None:
    return out
  heading = memory.mirror_directions(clearance.shape[-1])
  along = (-1,) + (1,) * (clearance.ndim - 1)
  return out + (jnp.where(flip.reshape(along), clearance[..., heading], clearance),)


def mirror_permutation(action_table: np.ndarray, names: list[str]) -> np.ndarray:
  """(K,) int32: the action that mirrors each one left-right (vy and yaw rate negated).

  A depth frame flipped left-right, with the victim's dy negated, is the mirror world,
  where the expert flies the mirrored action: the augmentation `train.mirror_prob` uses
  this map. Raises ValueError naming an action whose mirror is not in the table.
  """
  table = np.asarray(action_table, np.float64)
  mirrored = table * np.array([1.0, -1.0, 1.0, -1.0])
  perm = []
  for i, m in enumerate(mirrored):
    match = np.flatnonzero(np.all(np.abs(table - m) < 1e-6, axis=1))
    if match.size == 0:
      raise ValueError(f"action '{names[i]}' has no left-right mirror in sim.actions (an action "
                       f"with vy and yaw rate negated); add one or set train.mirror_prob = 0")
    perm.append(int(match[0]))
  return np.asarray(perm, np.int32)
