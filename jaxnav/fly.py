"""Closed-loop flights: `python -m jaxnav.fly --workdir=DIR [--split=test] [--which=best]`.

The trained model of DIR flies the held-out episodes of its split on its own: every control
step the camera is rendered, the frame goes through the model, and the action it predicts
is flown (it is also the action it is told it flew last). With a rules prior (the run's
`dagger.rules_prior`, or --rules_prior) the model also flies over the rule-based pilot: the
rules' action on the same frame gets that many nats on the model's log-probabilities, so
the model flies the rules' choice unless it prefers another by more. The rule-based pilot (the
expert's rules on the depth frame and victim vector alone, `jaxnav/expert/rules.py`) and
the expert fly the same episodes (same scenes, birds, start and victims, from the run's
config and seed), all without executed-action noise, for `data.steps_per_episode` steps. An
episode succeeds when the drone reaches a victim and never collides; `reached_first` counts
a victim reached before any collision.

Prints a table and writes DIR/fly/<name>.json, DIR/fly/<name>.png (outcomes of every pilot,
and the model's paths over the expert's, seen from above) and DIR/fly/<name>.mp4 (one
episode flown by the model beside the expert, with the depth frames it saw). <name> is the
split where the run's own settings are flown, and says what differs otherwise (e.g.
`tune-w1-veto`, `unseen-1000ep`, `test-stereo`), so no flight replaces another's report.
"""

from absl import flags

from jaxnav import cli, distributed

_WORKDIR = flags.DEFINE_string("workdir", None, "A directory written by jaxnav.train.",
                               required=True)
_SPLIT = flags.DEFINE_enum("split", "test", ["train", "val", "test", "tune", "unseen"],
                           "Whose episodes to fly; 'tune' (to choose by) and 'unseen' (to "
                           "report): scenes in no dataset (200 unless --episodes says otherwise).")
_WHICH = flags.DEFINE_enum("which", "best", ["best", "latest"], "Checkpoint: best val F1 or latest.")
_EPISODES = flags.DEFINE_integer("episodes", None, "Fly only the split's first N episodes "
                                 "('unseen': N new scenes).", lower_bound=1)
_SENSOR = flags.DEFINE_enum("sensor", "none", ["none", "stereo", "tof"], "What the model and the "
                            "rules see: the ideal depth, or every frame (and the ring's views) "
                            "as that sensor would report it (the run's `sensor` section, "
                            "render/noise.py).")
_RULES_PRIOR = flags.DEFINE_float("rules_prior", None, "Also fly the model over the rule-based "
                                  "pilot (row 'model+rules'): this many nats on the rules' action "
                                  "(0: not flown; default: the run's dagger.rules_prior).",
                                  lower_bound=0.0)
_VETO = flags.DEFINE_boolean("veto", None, "Fly the model (alone and over the rules) with the "
                             "rules' veto on its clearance: no level move toward scenery nearer "
                             "than expert.backoff_m in its ring's or memory's clearance (default: "
                             "the run's dagger.veto).")
_WORLDS = flags.DEFINE_integer("worlds", None, "Episodes flown at once (default: the run's "
                               "data.worlds_per_batch).", lower_bound=1)
_VIDEO = flags.DEFINE_boolean("video", True, "Also write DIR/fly/<name>.mp4: one episode flown "
                              "by the model beside the expert (one it failed, if any).")


def main(argv):
  cli.no_arguments(argv)
  from jaxnav.rollout import closed_loop  # pylint: disable=import-outside-toplevel
  closed_loop.fly(_WORKDIR.value, _SPLIT.value, _WHICH.value, _EPISODES.value,
                  video=_VIDEO.value, sensor=_SENSOR.value, rules_prior=_RULES_PRIOR.value,
                  veto=_VETO.value, worlds=_WORLDS.value,
                  progress=distributed.is_writer())


if __name__ == "__main__":
  cli.run(main, processes=True)
