"""Frame-wise action predictions for a folder of depth frames (seed paper, Algorithm 2).

  python -m jaxnav.predict --workdir=runs/default --frames=FOLDER --out=OUT \
      [--victims=FOLDER/victims.csv] [--labels=FOLDER/labels.csv] [--actions=FOLDER/actions.csv]
      [--odometry=FOLDER/odometry.csv] [--fov=DEG | --intrinsics=fx,fy,cx,cy]
      [--depth_unit=m|mm] [--aspect=crop|refuse] [--which=best] [--overwrite]

Every frame gets a prediction from the streaming step (the same logits as the paper's
T-frame sliding window); the first T-1 frames use a window padded with the first frame and
are flagged `padded=1` in predictions.csv (Algorithm 2 starts at frame T-1). Writes
predictions.csv, annotated/*.png, grid.png, distribution.png and, with --labels, metrics.json,
into OUT as a whole: a kill leaves the previous OUT (--overwrite replaces it at the end).

The model also takes the action flown before each frame: from --actions (a flight log, one
row per frame: the action flown after it, same format as labels.csv), else "unknown" (-1,
which training teaches through train.prev_action_dropout). Feeding back its own
predictions would contradict the recorded motion, which someone else flew. A model trained
with `model.odometry_embed_dim > 0` also needs the drone's velocity and angular velocity at
each frame (--odometry, the columns of `jaxnav.infer.frames.ODOMETRY_COLUMNS`).

Frames of another camera are shown to the model as its own camera (square pixels, the
trained `camera.fovy_deg`) would have seen them, with a warning for each change: another
aspect ratio is centre-cropped to the model's (--aspect=refuse refuses it); with the recorded
camera's vertical field of view (--fov) or intrinsics (--intrinsics, pixels of the recorded
frames, OpenCV/RealSense convention) a wider view is cropped to the model's, a narrower one
warned about (the model sees less than it was trained on). Float files (EXR, TIFF, .npy) hold
metres unless --depth_unit=mm; frames whose depths look like the wrong unit get a warning.
"""

from absl import flags

from jaxnav import cli
from jaxnav.errors import ConfigError

_WORKDIR = flags.DEFINE_string("workdir", None, "A directory written by jaxnav.train.", required=True)
_FRAMES = flags.DEFINE_string("frames", None, "Folder of depth frames.", required=True)
_OUT = flags.DEFINE_string("out", None, "Output folder (absent or empty unless --overwrite).",
                           required=True)
_VICTIMS = flags.DEFINE_string("victims", None, "CSV, one (dx, dy, dz, dist) m row per frame.")
_LABELS = flags.DEFINE_string("labels", None, "CSV of ground-truth labels: accuracy, macro-F1.")
_ACTIONS = flags.DEFINE_string("actions", None, "CSV of the action flown after each frame (else "
                               "unknown).")
_ODOMETRY = flags.DEFINE_string("odometry", None, "CSV, one (vx, vy, vz m/s, wx, wy, wz rad/s) "
                                "heading-frame row per frame.")
_FOV = flags.DEFINE_float("fov", None, "Vertical field of view of the recorded camera, degrees "
                          "(square pixels, centred); or --intrinsics.")
_INTRINSICS = flags.DEFINE_list("intrinsics", None, "fx,fy,cx,cy of the recorded camera in pixels "
                                "of its frames (OpenCV/RealSense convention); or --fov.")
_DEPTH_UNIT = flags.DEFINE_enum("depth_unit", "m", ["m", "mm"], "Unit of float frames (EXR, TIFF, "
                                ".npy); 16-bit PNGs are always millimetres.")
_ASPECT = flags.DEFINE_enum("aspect", "crop", ["crop", "refuse"], "Frames of another aspect ratio "
                            "than the model's: centre-crop them to it, or refuse them.")
_WHICH = flags.DEFINE_enum("which", "best", ["best", "latest"], "Checkpoint: best val F1 or latest.")
_OVERWRITE = flags.DEFINE_boolean("overwrite", False, "Replace --out when it holds files.")


def intrinsics(values):
  """--intrinsics as 4 floats (None when not given); ConfigError naming the flag if not."""
  if values is None:
    return None
  try:
    out = [float(v) for v in values]
  except ValueError:
    out = []
  if len(out) != 4:
    raise ConfigError(f"--intrinsics={','.join(values)}: expected fx,fy,cx,cy, 4 numbers "
                      f"(pixels)")
  return out


def main(argv):
  cli.no_arguments(argv)
  from jaxnav.infer.predict import predict_folder  # pylint: disable=import-outside-toplevel
  s = predict_folder(_WORKDIR.value, _FRAMES.value, _OUT.value, _VICTIMS.value, _LABELS.value,
                     _WHICH.value, _OVERWRITE.value, _ACTIONS.value, _ODOMETRY.value,
                     fovy_deg=_FOV.value, intrinsics=intrinsics(_INTRINSICS.value),
                     depth_unit=_DEPTH_UNIT.value, aspect=_ASPECT.value)
  print(f"{s['num_frames']} frames ({s['padded_frames']} padded) -> {_OUT.value}")
  print("counts: " + ", ".join(f"{k}={v}" for k, v in s["counts"].items()))
  if "accuracy" in s:
    print(f"accuracy {s['accuracy']:.4f}  macro-F1 {s['macro_f1']:.4f} (full windows)")


if __name__ == "__main__":
  cli.run(main)
