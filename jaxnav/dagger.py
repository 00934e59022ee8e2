"""DAgger: `python -m jaxnav.dagger --config=configs/default.py --workdir=DIR`.

Trains the run of the config in DIR first when it is not trained yet (as `jaxnav.train`
would), then runs `dagger.rounds` rounds. In each, the latest model flies the training
scenes on its own, the expert labels every frame from the state the model put the drone in,
and the model trains `dagger.epochs` more epochs on the dataset plus every recording so far.
Every round's model flies the `dagger.fly_split` scenes in closed loop beside the expert.

Writes DIR/dagger/round-NN/ (recording, training run, flights) and DIR/dagger/rounds.{json,
md,png}; a killed run resumes where it stopped. Overrides such as `--config.dagger.rounds=2`
work as in `jaxnav.train`.
"""

from jaxnav.training import cli


def _run(cfg, workdir):
  from jaxnav.training import dagger  # pylint: disable=import-outside-toplevel
  dagger.run(cfg, workdir)


if __name__ == "__main__":
  cli.config_command(_run, "Run directory (the trained run is round 0).")
