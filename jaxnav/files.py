"""Files a person or another run may read at any moment: written atomically, checked when read.

Every file jaxnav writes goes to a unique temporary name beside it (`.NAME.<pid>.<random>.tmp`)
and is renamed into place only when complete, so a kill leaves the old file or the new one,
never half of either, and two writers of one file never share a temporary. A command that
writes a workdir holds its lock (`workdir_lock`: WORKDIR/.lock), so two never write one at once.

In a job of several processes (`jaxnav.distributed`) process 0 writes these files and holds
the lock for the job; the others skip every write but those of their own files (`own=True`:
the shards of the batches they recorded).
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import inspect
import json
import os
import pathlib
import secrets
import shutil
import socket
import sys
import threading
import time

from jaxnav import distributed
from jaxnav.errors import DataError, WorkdirBusy, WorkdirError

LOCK_FILE = ".lock"


def sha256(path: str | os.PathLike) -> str:
  h = hashlib.sha256()
  with open(path, "rb") as f:
    for block in iter(lambda: f.read(1 << 20), b""):
      h.update(block)
  return h.hexdigest()


def folder_digests(folder: str | os.PathLike, skip=()) -> dict[str, str]:
  """{path relative to folder (with /): sha256} of every file under folder but those in skip."""
  folder = pathlib.Path(folder)
  out = {}
  for p in sorted(folder.rglob("*")):
    rel = p.relative_to(folder).as_posix()
    if p.is_file() and rel not in skip:
      out[rel] = sha256(p)
  return out


def temporary_name(path: pathlib.Path) -> pathlib.Path:
  """A hidden sibling of path no other writer uses: `.NAME.<pid>.<random>.tmp`."""
  return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


def atomic_write(path: str | os.PathLike, payload: bytes, own: bool = False) -> None:
  """Writes payload to path through a temporary of its own and a rename: a kill leaves the
  old file or the new, and concurrent writers of one path never share a temporary. In a job
  of several processes only process 0 writes, unless the file is this process's `own`."""
  if not (own or distributed.is_writer()):
    return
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


def write_json(path: str | os.PathLike, obj, sort_keys: bool = True, own: bool = False) -> None:
  """Writes obj as indented JSON, atomically (a reader never sees half a report). Keys are
  sorted unless `sort_keys` is False (reports a person reads keep their own order). `own`:
  as in `atomic_write`."""
  atomic_write(pathlib.Path(path), (json.dumps(obj, indent=1, sort_keys=sort_keys) + "\n").encode(),
               own)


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


def writable_folder(folder: str | os.PathLike, flag: str = "--workdir") -> pathlib.Path:
  """folder, made when missing and checked writable before any work starts: WorkdirError when
  a file stands where it or a parent should be; the OSError (read-only, no permission, a full
  disk) with the folder as its filename otherwise, which `jaxnav.cli` prints as one line."""
  folder = pathlib.Path(folder)
  if folder.is_symlink() and not folder.exists():
    raise WorkdirError(f"'{folder}' is a link to '{os.readlink(folder)}', which does not exist; "
                       f"point it at a folder, remove it, or choose another {flag}")
  for p in (folder, *folder.parents):
    if p.is_dir():
      break
    if p.exists():
      raise WorkdirError(f"'{p}' is a file, not a folder; pass a folder as {flag}" if p == folder
                         else f"'{p}' is a file, so the folder '{folder}' cannot be made there; "
                              f"choose another {flag}")
  try:
    folder.mkdir(parents=True, exist_ok=True)
    probe = temporary_name(folder / "write-check")
    fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    try:
      os.write(fd, b"jaxnav")
    finally:
      os.close(fd)
      probe.unlink()
  except OSError as e:
    raise OSError(e.errno, e.strerror, str(folder)) from e
  return folder


_held: dict[tuple[int, str], list] = {}   # (pid, lock file) -> [fd, depth]: this process's locks
_held_guard = threading.Lock()


@contextlib.contextmanager
def workdir_lock(workdir: str | os.PathLike, create: bool = True, flag: str = "--workdir"):
  """Holds the workdir's lock (WORKDIR/.lock: pid, host and command of the holder) for the block,
  so no other command writes the workdir meanwhile; re-entrant within one process (DAgger
  trains in-process). The workdir is made when missing (checked writable first,
  `writable_folder`); with create=False a missing one is left alone (the caller says what it
  lacks). WorkdirBusy naming the holder when another process has it. A lock left by a
  command that was killed (the kernel drops its flock) is taken over, saying so.

  In a job of several processes, process 0 takes it for the job (the others would refuse
  each other); every process raises its WorkdirBusy or WorkdirError.
  """
  folder = pathlib.Path(workdir)
  if not create and not folder.is_dir():
    yield folder
    return
  held = []

  def take():
    writable_folder(folder, flag)
    path = folder.resolve() / LOCK_FILE
    key = (os.getpid(), str(path))
    with _held_guard:
      if key in _held:
        _held[key][1] += 1
      else:
        _held[key] = [_take_lock(path, folder, flag), 1]
    held.append((path, key))

  distributed.first(f"the lock of '{folder}'", take)   # on process 0 only, in a job
  if not held:
    yield folder
    return
  path, key = held[0]
  try:
    yield folder
  finally:
    with _held_guard:
      entry = _held[key]
      entry[1] -= 1
      if entry[1] == 0:
        del _held[key]
        _give_lock_back(path, entry[0])


def locks_workdir(arg: str = "workdir", create: bool = True):
  """A decorator: the function holds the lock of the workdir passed as its argument `arg`
  (`workdir_lock`) while it runs."""

  def decorate(fn):
    signature = inspect.signature(fn)

    @functools.wraps(fn)
    def locked(*args, **kwargs):
      bound = signature.bind(*args, **kwargs)
      bound.apply_defaults()
      with workdir_lock(bound.arguments[arg], create):
        return fn(*args, **kwargs)
    return locked
  return decorate


def _holder(fd: int) -> str:
  """Who the lock file open at fd names ('' when it names no one)."""
  try:
    h = json.loads(os.pread(fd, 4096, 0).decode())
    return (f"pid {int(h['pid'])} on host {h['host']}, `{h['command']}`, since {h['started']}")
  except (ValueError, KeyError, TypeError, OSError):
    return ""


def _command_line() -> str:
  """This process's command as typed (`python -m jaxnav.train ...`, not the module's path)."""
  spec = getattr(sys.modules.get("__main__"), "__spec__", None)
  name = getattr(spec, "name", None)
  first = f"python -m {name}" if name and name != "__main__" else sys.argv[0]
  return " ".join([first, *sys.argv[1:]])


def _take_lock(path: pathlib.Path, folder: pathlib.Path, flag: str) -> int:
  while True:
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
      fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
      holder = _holder(fd) or "a process that has not yet written its name in it"
      os.close(fd)
      raise WorkdirBusy(f"'{folder}' is being written by another command ({holder}); two "
                        f"commands writing one workdir mix their outputs: wait for that one to "
                        f"end, or use another {flag}") from None
    except OSError as e:              # a file system without locks (ENOLCK): named
      os.close(fd)
      raise OSError(e.errno, e.strerror, str(path)) from e
    except BaseException:
      os.close(fd)
      raise
    try:   # released and removed by its last holder between our open and flock: open it again
      same = os.fstat(fd).st_ino == os.stat(path).st_ino
    except FileNotFoundError:
      same = False
    if same:
      break
    os.close(fd)
  stale = _holder(fd)
  try:
    os.ftruncate(fd, 0)
    os.pwrite(fd, (json.dumps(dict(pid=os.getpid(), host=socket.gethostname(),
                                   command=_command_line(),
                                   started=time.strftime("%Y-%m-%d %H:%M:%S"))) + "\n").encode(), 0)
  except BaseException:
    os.close(fd)
    raise
  if stale:
    print(f"note: took over the lock '{path}' of {stale}: that command ended without releasing "
          "it (killed), so no one else is writing here", file=sys.stderr)
  return fd


def _give_lock_back(path: pathlib.Path, fd: int) -> None:
  """Removes the lock file (while still holding it, so the next taker sees a new file) and
  releases it."""
  try:
    if os.stat(path).st_ino == os.fstat(fd).st_ino:
      path.unlink()
  except OSError:
    pass
  os.close(fd)
