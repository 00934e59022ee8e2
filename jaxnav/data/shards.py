"""Shard files: plain `.npz` archives written deterministically and atomically.

`np.savez` stamps every member with the current time, so two identical runs differ
byte for byte; here members get a fixed timestamp and a fixed order. A shard is
written to a temporary file and renamed into place only when complete, and the manifest
records its sha256, so a killed run never leaves a file a loader would accept.
No pickle anywhere: `np.load(..., allow_pickle=False)` reads every shard. Members are
stored uncompressed, so `map_npz` can also memory-map them in place.
"""

from __future__ import annotations

import hashlib
import io
import os
import pathlib
import struct
import zipfile

import numpy as np

from jaxnav.errors import DataError
from jaxnav.files import atomic_write, sha256

_EPOCH = (1980, 1, 1, 0, 0, 0)
_NPY_HEADERS = {(1, 0): np.lib.format.read_array_header_1_0,
                (2, 0): np.lib.format.read_array_header_2_0}


def write_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray], own: bool = False) -> str:
  """Writes arrays (sorted by name) to path atomically; returns the file's sha256. In a job
  of several processes only process 0 writes, unless the shard is this process's `own`
  (`files.atomic_write`)."""
  path = pathlib.Path(path)
  buf = io.BytesIO()
  with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
    for name in sorted(arrays):
      arr = np.ascontiguousarray(arrays[name])
      if arr.dtype == object:
        raise TypeError(f"array '{name}' has dtype object; shards never hold pickled data")
      member = io.BytesIO()
      np.lib.format.write_array(member, arr, allow_pickle=False)
      info = zipfile.ZipInfo(f"{name}.npy", date_time=_EPOCH)
      info.external_attr = 0o644 << 16
      zf.writestr(info, member.getvalue())
  payload = buf.getvalue()
  atomic_write(path, payload, own)
  return hashlib.sha256(payload).hexdigest()


# What mends a shard: the command that wrote it checks every shard of a finished dataset (or
# DAgger recording) against the manifest and records the batches of damaged or missing ones again.
FIX = ("rerun the command that wrote it with the same config and --workdir (`python -m "
       "jaxnav.generate`, or `jaxnav.dagger` for a DAgger round): it checks every shard "
       "against the manifest and records the damaged or missing ones again, byte for byte")


def _check_shard(path: pathlib.Path, expected_sha256: str | None) -> None:
  """DataError naming the shard when it is missing or (given its sha256) damaged."""
  if not path.is_file():
    raise DataError(f"shard '{path}' is missing; {FIX}")
  if expected_sha256 is not None and sha256(path) != expected_sha256:
    raise DataError(f"shard '{path}' is damaged (sha256 differs from the manifest); {FIX}")


def read_npz(path: str | os.PathLike, expected_sha256: str | None = None) -> dict[str, np.ndarray]:
  """Reads a shard, checking its sha256 first when one is given."""
  path = pathlib.Path(path)
  _check_shard(path, expected_sha256)
  try:
    with np.load(path, allow_pickle=False) as z:
      return {k: z[k] for k in z.files}
  except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
    raise DataError(f"shard '{path}' cannot be read ({e}); {FIX}") from e


def map_npz(path: str | os.PathLike, expected_sha256: str | None = None) -> dict[str, np.ndarray]:
  """A shard's arrays memory-mapped read-only where they lie in the file (nothing is read
  until indexed); the sha256 is checked first when one is given, as `read_npz` does.

  Works on the uncompressed archives `write_npz` makes: each member's bytes are a `.npy`
  file at a fixed offset (after its zip local header, whose name and extra lengths give it).
  """
  path = pathlib.Path(path)
  _check_shard(path, expected_sha256)
  out = {}
  try:
    with zipfile.ZipFile(path) as zf, open(path, "rb") as f:
      for info in zf.infolist():
        if info.compress_type != zipfile.ZIP_STORED or not info.filename.endswith(".npy"):
          raise DataError(f"shard '{path}' member '{info.filename}' is compressed or not an "
                          f"array; jaxnav writes uncompressed .npy members: {FIX}")
        f.seek(info.header_offset)
        local = f.read(30)
        if local[:4] != b"PK\x03\x04":
          raise ValueError(f"no local header for '{info.filename}'")
        name_len, extra_len = struct.unpack("<HH", local[26:30])
        f.seek(info.header_offset + 30 + name_len + extra_len)
        version = np.lib.format.read_magic(f)
        header = _NPY_HEADERS.get(version)
        if header is None:
          raise ValueError(f"'{info.filename}' is a .npy file of version {version}")
        shape, fortran, dtype = header(f)
        if dtype.hasobject:
          raise ValueError(f"'{info.filename}' holds Python objects")
        out[info.filename[:-4]] = np.memmap(path, dtype=dtype, mode="r", offset=f.tell(),
                                            shape=shape, order="F" if fortran else "C")
  except (zipfile.BadZipFile, ValueError, OSError, EOFError, struct.error) as e:
    raise DataError(f"shard '{path}' cannot be read ({e}); {FIX}") from e
  return out


