"""Shard files: plain `.npz` archives written deterministically and atomically.

`np.savez` stamps every member with the current time, so two identical runs differ
byte for byte; here members get a fixed timestamp and a fixed order. A shard is
written to `NAME.tmp` and renamed into place only when complete, and the manifest
records its sha256, so a killed run never leaves a file a loader would accept.
No pickle anywhere: `np.load(..., allow_pickle=False)` reads every shard. Members are
stored uncompressed, so `map_npz` can also memory-map them in place.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import pathlib
import shutil
import struct
import zipfile

import numpy as np

_EPOCH = (1980, 1, 1, 0, 0, 0)
_NPY_HEADERS = {(1, 0): np.lib.format.read_array_header_1_0,
                (2, 0): np.lib.format.read_array_header_2_0}


class DataError(RuntimeError):
  """A dataset on disk is missing, damaged or does not match what was asked for."""


def sha256(path: str | os.PathLike) -> str:
  h = hashlib.sha256()
  with open(path, "rb") as f:
    for block in iter(lambda: f.read(1 << 20), b""):
      h.update(block)
  return h.hexdigest()


def atomic_write(path: pathlib.Path, payload: bytes) -> None:
  """Writes payload to path via `NAME.tmp` and a rename: a kill leaves the old file or the new."""
  tmp = path.with_name(path.name + ".tmp")
  with open(tmp, "wb") as f:
    f.write(payload)
    f.flush()
    os.fsync(f.fileno())
  os.replace(tmp, path)


def check_free_folder(out: str | os.PathLike, replace: bool = False,
                      fix: str = "choose another folder") -> pathlib.Path:
  """FileExistsError unless `out` is absent or an empty folder (or any folder, if `replace`);
  a file is never taken for one. `fix` tells the user what to do about a full folder."""
  out = pathlib.Path(out)
  if out.exists() and not out.is_dir():
    raise FileExistsError(f"'{out}' is a file; choose a folder")
  if not replace and out.exists() and any(out.iterdir()):
    raise FileExistsError(f"'{out}' exists and is not empty; {fix}")
  return out


@contextlib.contextmanager
def folder_written_whole(out: str | os.PathLike, replace: bool = False):
  """Yields a hidden sibling folder to write into; moves it to `out` only when the block
  ends without an error, so a kill or an error leaves `out` as it was (and the partial
  folder `.NAME.partial`, which the next run clears). `out` must be absent or empty unless
  `replace`, which removes it just before the move (`check_free_folder`)."""
  out = check_free_folder(out, replace)
  tmp = out.with_name(f".{out.name}.partial")
  shutil.rmtree(tmp, ignore_errors=True)
  tmp.mkdir(parents=True)
  try:
    yield tmp
  except BaseException:
    shutil.rmtree(tmp, ignore_errors=True)
    raise
  if out.is_dir():
    shutil.rmtree(out)
  os.replace(tmp, out)


def write_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> str:
  """Writes arrays (sorted by name) to path atomically; returns the file's sha256."""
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
  atomic_write(path, payload)
  return hashlib.sha256(payload).hexdigest()


def _check_shard(path: pathlib.Path, expected_sha256: str | None) -> None:
  """DataError naming the shard when it is missing or (given its sha256) damaged."""
  if not path.is_file():
    raise DataError(f"shard '{path}' is missing; regenerate the dataset (python -m jaxnav.generate)")
  if expected_sha256 is not None and sha256(path) != expected_sha256:
    raise DataError(f"shard '{path}' is damaged (sha256 differs from the manifest); "
                    "delete it and rerun `python -m jaxnav.generate` on the same workdir to rebuild it")


def read_npz(path: str | os.PathLike, expected_sha256: str | None = None) -> dict[str, np.ndarray]:
  """Reads a shard, checking its sha256 first when one is given."""
  path = pathlib.Path(path)
  _check_shard(path, expected_sha256)
  try:
    with np.load(path, allow_pickle=False) as z:
      return {k: z[k] for k in z.files}
  except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
    raise DataError(f"shard '{path}' cannot be read ({e}); delete it and regenerate") from e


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
                          "array; jaxnav writes uncompressed .npy members (regenerate it)")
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
    raise DataError(f"shard '{path}' cannot be read ({e}); delete it and regenerate") from e
  return out


def write_json(path: str | os.PathLike, obj, sort_keys: bool = True) -> None:
  """Writes obj as indented JSON, atomically (a reader never sees half a report). Keys are
  sorted unless `sort_keys` is False (reports a person reads keep their own order)."""
  atomic_write(pathlib.Path(path), (json.dumps(obj, indent=1, sort_keys=sort_keys) + "\n").encode())


def read_json_text(path: str | os.PathLike, fix: str = "delete it and regenerate",
                   error: type[Exception] = DataError) -> str:
  """The text of the JSON file at path, checked to parse; `error` naming the file (and `fix`,
  how to mend it) when it is missing or damaged: cut short, garbage bytes, not JSON."""
  path = pathlib.Path(path)
  try:
    text = path.read_bytes().decode()
    json.loads(text)
  except FileNotFoundError:
    raise error(f"'{path}' is missing; {fix}") from None
  except ValueError as e:        # JSONDecodeError, UnicodeDecodeError
    raise error(f"'{path}' is damaged ({e}); {fix}") from e
  return text


def read_json(path: str | os.PathLike, fix: str = "delete it and regenerate"):
  """The JSON in path; DataError as `read_json_text` when it is missing or damaged."""
  return json.loads(read_json_text(path, fix))
