"""The training loss: (class- and sample-) weighted cross-entropy over the action logits."""

from __future__ import annotations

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
