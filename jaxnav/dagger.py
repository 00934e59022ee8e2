"""DAgger: `python -m jaxnav.dagger --config=configs/default.py --workdir=DIR`.

Trains the run of the config in DIR first when it is not trained yet (as `jaxnav.train`
would), then runs `dagger.rounds` rounds. In each, the latest model flies the training
scenes on its own, the expert labels every frame from the state the model put the drone in,
and the model trains `dagger.epochs` more epochs on the dataset plus every recording so far.
Every round's model flies the `dagger.fly_split` scenes in closed loop beside the rule-based
pilot and the expert.

Writes DIR/dagger/round-NN/ (recording, training run, flights) and DIR/dagger/rounds.{json,
md,png}; a killed run resumes where it stopped. Overrides such as `--config.dagger.rounds=2`
work as in `jaxnav.train`.
"""

from absl import flags

from jaxnav import cli, distributed

_CONFIG = cli.define_config()
_WORKDIR = flags.DEFINE_string("workdir", None, "Run directory (the trained run is round 0).",
                               required=True)


def main(argv):
  cli.no_arguments(argv)
  from jaxnav.pipelines import dagger  # pylint: disable=import-outside-toplevel
  dagger.run(cli.config_value(_CONFIG), _WORKDIR.value, progress=distributed.is_writer())


if __name__ == "__main__":
  cli.run(main, processes=True)
