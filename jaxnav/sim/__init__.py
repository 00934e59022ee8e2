"""How the drone moves: a quadrotor stepped with mjx.step under a cascaded controller, birds, collisions."""

import contextlib
import io

_QUIET = ("Failed to import warp:", "Failed to import mujoco_warp:")


def _import_mjx() -> None:
  """Imports mujoco.mjx without the two lines it prints when its optional MuJoCo Warp backend
  is not installed (users read them as errors); anything else it prints is passed on."""
  out = io.StringIO()
  with contextlib.redirect_stdout(out):
    from mujoco import mjx  # noqa: F401  pylint: disable=import-outside-toplevel,unused-import
  for line in out.getvalue().splitlines():
    if not line.startswith(_QUIET):
      print(line)


_import_mjx()
