"""Figures every command writes: matplotlib without a screen, and PNGs saved atomically."""

from __future__ import annotations

import io
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top,wrong-import-position

from jaxnav.files import atomic_write  # pylint: disable=g-import-not-at-top,wrong-import-position

__all__ = ["plt", "save_figure"]


def save_figure(fig, path, dpi: int = 110, tight: bool = True) -> pathlib.Path:
  """Writes fig as a PNG at path atomically (a kill mid-write leaves the old picture or the
  new, never half of one) and closes it."""
  path = pathlib.Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  buf = io.BytesIO()
  fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight" if tight else None)
  plt.close(fig)
  atomic_write(path, buf.getvalue())
  return path
