"""How well the scripted expert flies: success, collisions and timeouts over many episodes.

  python -m jaxnav.benchmark expert --config=configs/default.py --episodes=60 --noise=0,0.1
  python -m jaxnav.benchmark expert --config.scene.area_m=60      # any config field

Flies the episodes of the config's seed (the same scenes `generate` writes) without
rendering, once per executed-action noise level: 0 is the expert itself, the config's
`expert.action_noise_prob` is how the dataset is flown. An episode succeeds when the drone
reaches a victim and never collides in its `data.steps_per_episode` steps (the manifest's
`expert.success_rate`). Failures are split into bird collisions, scenery collisions and
timeouts. `reached_first` is the fraction that reach a victim before any collision (a
bird may still hit the drone later, on its way to the next victim). Writes expert.json
(the rates per noise level, and the ids of the episodes behind each kind of failure) and
expert.png (outcomes per noise level, and the paths of one batch of episodes seen from
above).
"""

from __future__ import annotations

import pathlib

import numpy as np
from absl import flags

from jaxnav import cli
from jaxnav.reporting import device_name, print_table, write_results
from jaxnav.rollout.flights import failures, fly, plot, summary
from jaxnav.sim.env import Env

_CONFIG = cli.define_config("configs/default.py")
_EPISODES = flags.DEFINE_integer("episodes", None, "Episodes 0..N-1 (default: data.num_episodes).",
                                 lower_bound=1)
_NOISE = cli.define_numbers("noise", None, "Executed-action noise levels (default: 0 and the "
                            "config's expert.action_noise_prob).", kind=float)
_WORLDS = flags.DEFINE_integer("worlds", None, "Worlds per call (default: data.worlds_per_batch).",
                               lower_bound=1)
_OUT = flags.DEFINE_string("out", "runs/benchmarks", "Output folder.")


def run():
  cfg = cli.config_value(_CONFIG)
  config_file = cli.config_file()
  episodes = _EPISODES.value or cfg.data.num_episodes
  worlds = _WORLDS.value or cfg.data.worlds_per_batch
  noises = (_NOISE.value if _NOISE.value is not None
            else sorted({0.0, cfg.expert.action_noise_prob}))
  per_noise = fly(Env(cfg), episodes, noises, worlds)
  rows = [summary(flights, cfg.sim.control_dt_s, noise=noise)
          for noise, flights in zip(noises, per_noise)]
  title = f"{cfg.expert.policy} expert, {config_file} {' '.join(cli.overrides())}".strip()
  print(f"device: {device_name()}; {title}")
  print_table(rows)
  out = pathlib.Path(_OUT.value)
  out.mkdir(parents=True, exist_ok=True)
  plot(out / "expert.png", rows, [f"noise {r['noise']:g}" for r in rows], per_noise[0], title,
       caption=f" (noise {rows[0]['noise']:g})")
  ids = np.arange(episodes)
  print("results:", write_results(out, "expert", rows,
                                  dict(config=config_file, overrides=cli.overrides(),
                                       failures=[failures(f, ids) for f in per_noise])),
        "and", out / "expert.png")
