"""How far out does the ring of range cameras see a bird? Geometry, no flights.

  python experiments/closed_loop/ring_birds.py [--pixels=8,16] [--config=configs/default.py]
                                               [--samples=20000] [--out=runs/ring_birds]

A bird is a sphere (`scene.randomize.BIRD_RADIUS_M`); one of the ring's N x N views
(`render/ring.py`, 90 degrees both ways) sees it when a ray through a pixel centre
(`raycast.ray_directions`) meets the sphere. For each N of --pixels and each distance out to
the ring's range, birds are placed at random in the view (uniform over the view's square of
tangents, radius uniform) and the fraction a ray meets is counted. The gap between rays
grows with the distance, so a small bird far out falls between them: the ring's clearance,
and everything a pilot reads from it, then shows no bird there.

Prints a table and writes ring_birds.json and ring_birds.png under --out.
"""

import argparse
import pathlib

import numpy as np

from jaxnav import config as jconfig
from jaxnav.figures import plt, save_figure
from jaxnav.render import raycast, ring
from jaxnav.reporting import print_table, write_results
from jaxnav.scene.randomize import BIRD_RADIUS_M


def seen_fraction(rays: np.ndarray, distance_m: float, samples: int, rng) -> float:
  """Fraction of `samples` birds at `distance_m` in the view whose sphere a ray of (R, 3)
  unit `rays` (the camera frame, looking along -z) meets."""
  tan = rng.uniform(-1.0, 1.0, (samples, 2))        # the view is 90 degrees: tangents in [-1, 1]
  centre = np.concatenate([tan, -np.ones((samples, 1))], 1)
  centre *= distance_m / np.linalg.norm(centre, axis=1, keepdims=True)
  radius = rng.uniform(*BIRD_RADIUS_M, samples)
  along = centre @ rays.T                                        # (samples, R)
  miss2 = np.sum(centre ** 2, 1, keepdims=True) - along ** 2     # squared distance ray-centre
  return float(np.mean(np.any((along > 0) & (miss2 < radius[:, None] ** 2), axis=1)))


def main():
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--pixels", default="8,16", help="ring views of N x N pixels, comma-separated")
  p.add_argument("--config", default="configs/default.py")
  p.add_argument("--samples", type=int, default=20000)
  p.add_argument("--out", default="runs/ring_birds")
  args = p.parse_args()
  cfg = jconfig.load_config_file(args.config)
  distances = np.arange(1.0, cfg.camera.ring_range_m + 0.25, 0.5)
  rng = np.random.default_rng(0)
  table = {}
  for n in (int(x) for x in args.pixels.split(",")):
    cfg.camera.ring_pixels = n
    rays = raycast.ray_directions(ring.spec_of(cfg.camera, radius_m=1.0).view)
    table[n] = [seen_fraction(rays, d, args.samples, rng) for d in distances]
  rows = [dict(distance_m=f"{d:g}", **{f"{n}px": f"{100 * f[i]:.1f}%" for n, f in table.items()})
          for i, d in enumerate(distances)]
  print(f"birds of radius {BIRD_RADIUS_M[0]:g}-{BIRD_RADIUS_M[1]:g} m that a ray of the ring's "
        f"views meets ({args.samples} at each distance):")
  print_table(rows)
  out = pathlib.Path(args.out)
  written = write_results(out, "ring_birds", rows, dict(
      distances_m=distances.tolist(), bird_radius_m=BIRD_RADIUS_M, samples=args.samples,
      seen={f"{n}px": f for n, f in table.items()}))
  fig, ax = plt.subplots(figsize=(5, 3.5))
  for n, f in table.items():
    ax.plot(distances, f, marker="o", label=f"{n}x{n} px views")
  ax.set(xlabel="distance to the bird (m)", ylabel="birds a ray meets", ylim=(0, 1.02),
         title="what the ring sees of a bird")
  ax.legend()
  png = save_figure(fig, out / "ring_birds.png", dpi=100)
  print(f"wrote {written} and {png}")


if __name__ == "__main__":
  main()
