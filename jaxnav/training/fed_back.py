"""The model fed its own predictions on recorded frames: what a policy that flies what it predicts
would score on them (for a model that takes the action flown last as an input)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxnav.models import streaming
from jaxnav.training import parallel, windows


class EpisodeStreams:
  """A split's episodes laid out side by side as streams, once, for `logits` every epoch.

  Frames are stored in (episode, step) order: each episode becomes one column, its frames
  the rows, in blocks of `episodes_per_call` columns (the last one padded with empty
  streams: depth 0 = no return). Only the layout is kept; each block's frames are read
  from the split when it runs, so a split left in its memory-mapped shards costs one
  block of host memory, not the whole split.
  """

  def __init__(self, s: windows.Split, episodes_per_call: int = 256):
    episodes, first, col = np.unique(s.episode, return_index=True, return_inverse=True)
    row = np.arange(len(col)) - first[col]
    self.steps, self.width = int(row.max()) + 1, min(len(episodes), episodes_per_call)
    # the depth frames stay where the split keeps them; victims, odometry and the remembered
    # clearance are a few floats
    self.fields = (s.host_depth, np.asarray(s.data["victim"]), np.asarray(s.data["odometry"]))
    if "clearance" in s.data:
      self.fields += (np.asarray(s.data["clearance"]),)
    ends = np.asarray(s.ends)
    self.num_windows = len(ends)
    self.blocks = []                  # (frames, their rows and columns, windows, rows, cols)
    for start in range(0, len(episodes), self.width):
      sel = np.flatnonzero((col >= start) & (col < start + self.width))
      here = np.flatnonzero((col[ends] >= start) & (col[ends] < start + self.width))
      self.blocks.append((sel, row[sel], col[sel] - start, here, row[ends[here]],
                          col[ends[here]] - start))

  def _laid_out(self, sel, rows, cols) -> tuple:
    """Each field's frames `sel` as (steps, width, ...), zeros where a stream has none."""
    out = []
    for values in self.fields:
      frames = np.asarray(values[sel])
      laid = np.zeros((self.steps, self.width) + frames.shape[1:], frames.dtype)
      laid[rows, cols] = frames
      out.append(laid)
    return tuple(out)

  def logits(self, stream_fn, params, model, mesh=None) -> np.ndarray:
    """(W, K) logits at the split's window ends, each stream fed its own predictions
    (`stream_fn` = `streaming.make_stream_fn(model, seq_len)`).

    mesh: params replicated on it; the streams are then replicated too and every device
    runs them all (cheap next to training, and readable on every process).
    """
    out = None
    for sel, frame_rows, frame_cols, here, rows, cols in self.blocks:
      depth, victims, odo, *clear = parallel.replicate(self._laid_out(sel, frame_rows, frame_cols),
                                                       mesh)
      logits = np.asarray(stream_fn(params, model.depth01(jnp.asarray(depth)),
                                    victims, None, odo, *clear))
      if out is None:
        out = np.zeros((self.num_windows, logits.shape[-1]), np.float32)
      out[here] = logits[rows, cols]
    return out


def own_logits(model, params, s: windows.Split, seq_len: int,
               stream_fn=None, episodes_per_call: int = 256) -> np.ndarray:
  """(W, K) logits at the split's window ends when every episode is streamed through the
  model with its own previous prediction as the action flown last (no flight log).

  The windowed evaluation gives the model the action the expert's drone flew; a policy
  flying on its own has only what it predicted itself, so an error at a manoeuvre's first
  frame is fed back into the next. The frames are the recorded ones (this is not closed
  loop: the drone's path does not change), all episodes streamed side by side
  (`EpisodeStreams`; build one to reuse the layout, as training does every epoch).
  stream_fn: `streaming.make_stream_fn(model, seq_len)`, to reuse its compilation;
  episodes_per_call: streams per call (the last call is padded to as many).
  """
  run = stream_fn or streaming.make_stream_fn(model, seq_len)
  return EpisodeStreams(s, episodes_per_call).logits(run, params, model)
