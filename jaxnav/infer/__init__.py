"""Inference on depth streams: a per-frame streaming step (cached CNN features) and frame folders."""

from jaxnav.infer.streaming import (
    StreamState,
    init_state,
    make_step,
    run_sequence,
)

__all__ = ['StreamState', 'init_state', 'make_step', 'run_sequence']
