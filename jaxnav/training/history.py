"""A run's metrics.jsonl: one JSON line per epoch, appended as it ends; cut lines are detected."""

from __future__ import annotations

import json
import pathlib

from jaxnav.errors import DataError

METRICS_FILE = "metrics.jsonl"


def read_metrics(path: pathlib.Path) -> list[dict]:
  """The epochs of a metrics.jsonl file (empty when it does not exist).

  A last line without its newline was cut by a kill while being written: it is left out (its
  epoch comes after the last checkpoint, so a resume redoes it). Any other damaged line is a
  DataError naming the file and line.
  """
  if not path.is_file():
    return []
  lines = path.read_bytes().split(b"\n")
  out = []
  for i, line in enumerate(lines, 1):
    if not line.strip():
      continue
    try:
      record = json.loads(line)
    except ValueError as e:         # JSONDecodeError, UnicodeDecodeError
      if i == len(lines):           # no newline after it
        break
      raise DataError(f"line {i} of '{path}' is damaged ({e}); delete that line (its epoch's "
                      "metrics are lost, the checkpoints are not affected) and rerun") from e
    if not isinstance(record, dict) or "epoch" not in record:
      raise DataError(f"line {i} of '{path}' is not an epoch's metrics; delete that line and rerun")
    out.append(record)
  return out
