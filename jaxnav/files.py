"""Files a person or another run may read at any moment: written atomically, checked when read.

Every file jaxnav writes goes to a unique temporary name beside it (`.NAME.<pid>.<random>.tmp`)
and is renamed into place only when complete, so a kill leaves the old file or the new one,
never half of either, and two writers of one file never share a temporary.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import pathlib
import secrets
import shutil

from jaxnav.errors import DataError


def sha256(path: str | os.PathLike) -> str:
  h = hashlib.sha256()
  with open(path, "rb") as f:
    for block in iter(lambda: f.read(1 << 20), b""):
      h.update(block)
  return h.hexdigest()


def temporary_name(path: pathlib.Path) -> pathlib.Path:
  """A hidden sibling of path no other writer uses: `.NAME.<pid>.<random>.tmp`."""
  return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


def atomic_write(path: str | os.PathLike, payload: bytes) -> None:
  """Writes payload to path through a temporary of its own and a rename: a kill leaves the
  old file or the new, and concurrent writers of one path never share a temporary."""
  path = pathlib.Path(path)
  tmp = temporary_name(path)
  try:
    with open(tmp, "wb") as f:
      f.write(payload)
      f.flush()
      os.fsync(f.fileno())
    os.replace(tmp, path)
  except BaseException:
    tmp.unlink(missing_ok=True)
    raise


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
