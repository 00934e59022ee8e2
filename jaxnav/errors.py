"""Errors a user can cause and fix: each message names the thing (a field, a file, a folder) and the fix.

Every command-line entry point prints one of these as a single `error: ...` line and exits
with status 1 (`jaxnav.cli`); anything else is a bug and keeps its traceback.
"""


class UserError(Exception):
  """A problem the user can fix; the message says what and how."""


class ConfigError(UserError, ValueError):
  """A config with an unknown field or an impossible value."""


class DataError(UserError, RuntimeError):
  """A dataset or recording on disk that is missing, damaged, or made with another config."""


class CheckpointError(UserError, RuntimeError):
  """A workdir with no usable checkpoint, or one made with an incompatible config."""


class TrainingDiverged(UserError, FloatingPointError):
  """The loss became NaN or inf; the message names the step and the last verified checkpoint."""


class WorkdirError(UserError, RuntimeError):
  """A --workdir (or --out) that cannot be written: a file where a folder should be."""


class WorkdirBusy(WorkdirError):
  """A workdir another command is writing now (it holds the workdir's lock)."""


class FramesError(UserError, ValueError):
  """A folder of recorded frames (or its CSV files) that cannot be used as given."""


class ExportError(UserError, RuntimeError):
  """A missing or unreadable export folder."""


class DistributedError(UserError, RuntimeError):
  """A job of several processes that cannot start or go on: a process that does not come to a
  sync within its timeout, failed, or was killed (`jaxnav.distributed` names it)."""
