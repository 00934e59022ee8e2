"""The training loss: (class- and sample-) weighted cross-entropy over the action logits, against
the expert's label or against a distribution over actions (its scores at a temperature), and
the expected cost of the policy under the expert's scores (AggreVaTe's cost-to-go, Ross and
Bagnell 2014)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax


def _weighted_mean(per_sample, labels, weights, sample_weights):
  """sum_i w_i x_i / sum_i w_i, w_i = weights[labels_i] * sample_weights_i (None: 1)."""
  if weights is None and sample_weights is None:
    return jnp.mean(per_sample)
  w = jnp.ones_like(per_sample) if weights is None else weights[labels]
  w = w if sample_weights is None else w * sample_weights
  return jnp.sum(w * per_sample) / jnp.maximum(jnp.sum(w), 1e-12)


def weighted_cross_entropy(logits, labels, weights, sample_weights=None):
  """sum_i w_i CE_i / sum_i w_i with w_i = weights[y_i] * sample_weights_i (PyTorch's weighted
  mean); both None is plain CE (Eq. 3)."""
  return _weighted_mean(optax.softmax_cross_entropy_with_integer_labels(logits, labels), labels,
                        weights, sample_weights)


def score_targets(scores, temperature: float):
  """(B, K) the distribution over actions a teacher's scores (B, K) give at a temperature:
  softmax(scores / temperature). Equally good actions share the mass; one predicted to
  collide (collision_penalty below) gets none."""
  return jax.nn.softmax(scores / temperature, axis=-1)


def regret(scores):
  """(B, K) what each action gives up against the teacher's best (>= 0): max(scores) - scores.
  An action predicted to collide costs about `expert.collision_penalty`; one whose command is
  near the wanted manoeuvre's costs little."""
  return jnp.max(scores, axis=-1, keepdims=True) - scores


def expected_cost(logits, scores, labels, weights, sample_weights=None):
  """The weighted mean over samples of sum_a softmax(logits)_a * regret(scores)_a: the cost of
  the policy's whole distribution. Unlike a cross-entropy, which pulls toward the good actions
  and pushes every other one down alike, it pushes hardest on the mass of the actions that
  crash. The weights are `weighted_cross_entropy`'s (the label's class weight)."""
  cost = jnp.sum(jax.nn.softmax(logits, axis=-1) * regret(scores), axis=-1)
  return _weighted_mean(cost, labels, weights, sample_weights)


def weighted_soft_cross_entropy(logits, targets, labels, weights, sample_weights=None):
  """`weighted_cross_entropy` against target distributions (B, K) instead of labels; the
  class weight of a sample is its label's (the targets' argmax)."""
  return _weighted_mean(optax.softmax_cross_entropy(logits, targets), labels, weights,
                        sample_weights)
