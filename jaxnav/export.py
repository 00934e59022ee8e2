"""Serialises a trained model with `jax.export` for runtimes that need only jax, numpy and flatbuffers.

  python -m jaxnav.export --workdir=runs/default --out=exported/ [--which=best]

Writes to the --out folder (params baked in as constants, batch 1, float32, lowered for the
CPU and CUDA):
  stream_step.jaxexport  (buffer (1,T,h,w,C), victims (1,T,4), count (1,) int32,
                          depth_mm (1,H,W) float32 millimetres, victim (1,4) m,
                          prev_action (1,) int32, odometry (1,6)) -> (buffer, victims, count,
                          logits (1,K))
  window.jaxexport       (depth_mm (1,T,H,W), victims (1,T,4) m, prev_action (1,) int32,
                          odometry (1,6)) -> logits (1,K)
  export.json            the input contract (units, scaling, which inputs the model uses),
                          shapes, the model's config and the action names
The model's input contract is inside the exported functions: they take raw depth in
millimetres. Use: `exp = jax.export.deserialize(bytearray(open(f, "rb").read()));
exp.call(*args)` (jax, numpy and flatbuffers installed); start the stream with zero buffers and
count 0 (the first frame fills the window).
"""

from absl import flags

from jaxnav import cli

_WORKDIR = flags.DEFINE_string("workdir", None, "A directory written by jaxnav.train.", required=True)
_OUT = flags.DEFINE_string("out", None, "Output folder.", required=True)
_WHICH = flags.DEFINE_enum("which", "best", ["best", "latest"], "Checkpoint: best val F1 or latest.")


def main(argv):
  cli.no_arguments(argv)
  from jaxnav.infer import export  # pylint: disable=import-outside-toplevel
  out = export.export_workdir(_WORKDIR.value, _OUT.value, _WHICH.value)
  print(f"wrote {out / export.STREAM_FILE}, {out / export.WINDOW_FILE}, {out / export.META_FILE}")


if __name__ == "__main__":
  cli.run(main)
