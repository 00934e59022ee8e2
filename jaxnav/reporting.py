"""Reports a person reads: tables printed and in markdown, JSON results stamped with the device and date."""

import pathlib
import platform
import time

import jax

from jaxnav.files import write_json


def device_name() -> str:
  d = jax.devices()[0]
  kind = getattr(d, "device_kind", d.platform)
  return f"{d.platform}:{kind} x{jax.device_count()} ({platform.node()})"


def timed(fn, *args, repeats: int = 3):
  """(compile+first call seconds, best steady-state seconds) of fn(*args)."""
  t = time.perf_counter()
  jax.block_until_ready(fn(*args))
  first = time.perf_counter() - t
  best = float("inf")
  for _ in range(repeats):
    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    best = min(best, time.perf_counter() - t)
  return first, best


def write_results(out: str, name: str, rows: list[dict], extra: dict | None = None) -> pathlib.Path:
  path = pathlib.Path(out)
  path.mkdir(parents=True, exist_ok=True)
  target = path / f"{name}.json"
  write_json(target, dict(device=device_name(), date=time.strftime("%Y-%m-%d"), rows=rows,
                          **(extra or {})), sort_keys=False)
  return target


def print_table(rows: list[dict]) -> None:
  """rows as an aligned text table; the columns are every row's keys in order (missing: blank)."""
  if not rows:
    return
  keys = list(dict.fromkeys(k for r in rows for k in r))
  cell = lambda r, k: "" if r.get(k) is None else f"{r[k]}"
  widths = [max(len(k), *(len(cell(r, k)) for r in rows)) for k in keys]
  print(" | ".join(k.ljust(w) for k, w in zip(keys, widths)))
  print("-+-".join("-" * w for w in widths))
  for r in rows:
    print(" | ".join(cell(r, k).ljust(w) for k, w in zip(keys, widths)))


def markdown_table(rows: list[dict], columns: list[str]) -> list[str]:
  """The lines of a markdown table of rows (floats to 4 decimals, missing values empty)."""
  def fmt(v):
    return f"{v:.4f}" if isinstance(v, float) else ("" if v is None else str(v))
  return (["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
          + ["| " + " | ".join(fmt(r.get(c)) for c in columns) + " |" for r in rows])
