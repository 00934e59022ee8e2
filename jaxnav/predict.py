"""Frame-wise action predictions for a folder of depth frames (seed paper, Algorithm 2).

  python -m jaxnav.predict --workdir=runs/default --frames=FOLDER --out=OUT \
      [--victims=FOLDER/victims.csv] [--labels=FOLDER/labels.csv] [--actions=FOLDER/actions.csv]
      [--odometry=FOLDER/odometry.csv] [--which=best] [--overwrite]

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
"""

from absl import flags

from jaxnav import cli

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
_WHICH = flags.DEFINE_enum("which", "best", ["best", "latest"], "Checkpoint: best val F1 or latest.")
_OVERWRITE = flags.DEFINE_boolean("overwrite", False, "Replace --out when it holds files.")


def main(argv):
  cli.no_arguments(argv)
  from jaxnav.infer.predict import predict_folder  # pylint: disable=import-outside-toplevel
  s = predict_folder(_WORKDIR.value, _FRAMES.value, _OUT.value, _VICTIMS.value, _LABELS.value,
                     _WHICH.value, _OVERWRITE.value, _ACTIONS.value, _ODOMETRY.value)
  print(f"{s['num_frames']} frames ({s['padded_frames']} padded) -> {_OUT.value}")
  print("counts: " + ", ".join(f"{k}={v}" for k, v in s["counts"].items()))
  if "accuracy" in s:
    print(f"accuracy {s['accuracy']:.4f}  macro-F1 {s['macro_f1']:.4f} (full windows)")


if __name__ == "__main__":
  cli.run(main)
