"""The training loss: (class- and sample-) weighted cross-entropy over the action logits, against
the expert's label or against a distribution over actions (its scores at a temperature)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax


def weighted_cross_entropy(logits, labels, weights, sample_weights=None):
  """sum_i w_i CE_i / sum_i w_i with w_i = weights[y_i] * sample_weights_i (PyTorch's weighted
  mean); both None is plain CE (Eq. 3)."""
  ce = optax.softmax_cross_entropy_with_integer_labels(logits, labels)
  if weights is None and sample_weights is None:
    return jnp.mean(ce)
  w = jnp.ones_like(ce) if weights is None else weights[labels]
  w = w if sample_weights is None else w * sample_weights
  return jnp.sum(w * ce) / jnp.maximum(jnp.sum(w), 1e-12)


def score_targets(scores, temperature: float):
  """(B, K) the distribution over actions a teacher's scores (B, K) give at a temperature:
  softmax(scores / temperature). Equally good actions share the mass; one predicted to
  collide (collision_penalty below) gets none."""
  return jax.nn.softmax(scores / temperature, axis=-1)


def weighted_soft_cross_entropy(logits, targets, labels, weights, sample_weights=None):
  """`weighted_cross_entropy` against target distributions (B, K) instead of labels; the
  class weight of a sample is its label's (the targets' argmax)."""
  ce = optax.softmax_cross_entropy(logits, targets)
  if weights is None and sample_weights is None:
    return jnp.mean(ce)
  w = jnp.ones_like(ce) if weights is None else weights[labels]
  w = w if sample_weights is None else w * sample_weights
  return jnp.sum(w * ce) / jnp.maximum(jnp.sum(w), 1e-12)
