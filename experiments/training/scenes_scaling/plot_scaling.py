"""Val macro-F1 of the frames-only `configs/gpu.py` model against the number of training
scenes (one H200, 2026-12-16): reads the metrics.jsonl files kept under experiments/ and writes
experiments/training/scenes_scaling/scaling.png.

  python experiments/training/scenes_scaling/plot_scaling.py
"""

import json
import pathlib

try:  # the plotting helpers' module, before and after the package's restructuring
  from jaxnav.evaluation.plots import plt, save_figure
except ImportError:
  from jaxnav.figures import plt, save_figure

HERE = pathlib.Path(__file__).resolve().parent
EXPERIMENTS = HERE.parent.parent
RUNS = {  # label: (metrics.jsonl, train scenes); 10 epochs each, batch 256, bf16
    "1,000 episodes (the DAgger seeds' dataset, seed 0; H100)":
        (EXPERIMENTS / "closed_loop/dagger/gpu_config_h100_three_seeds/seed0/metrics.jsonl", 697),
    "4,000 episodes": (HERE / "gpu_4000_episodes/metrics.jsonl", 2788),
    "8,000 episodes": (HERE / "gpu_8000_episodes/metrics.jsonl", 5569),
}


def main():
  fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 3.8))
  best = []
  for label, (path, scenes) in RUNS.items():
    epochs = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    f1 = [e["val/macro_f1"] for e in epochs]
    ax.plot([e["epoch"] for e in epochs], f1, marker="o", label=f"{label}: {scenes} train scenes")
    best.append((scenes, max(f1)))
  ax.axhline(0.80, color="gray", ls="--", lw=1, label="the CPU default's target (0.80)")
  ax.set(xlabel="epoch", ylabel="val macro-F1", title="Frames-only model, one H200")
  ax.legend(fontsize=7)
  bx.plot(*zip(*best), marker="o")
  for scenes, f1 in best:
    bx.annotate(f"{f1:.3f}", (scenes, f1), textcoords="offset points", xytext=(-14, -14))
  bx.set_xscale("log")
  bx.set_xticks([s for s, _ in best], [f"{s:,}" for s, _ in best])
  bx.minorticks_off()
  bx.margins(x=0.12, y=0.12)
  bx.set(xlabel="training scenes (log)", ylabel="best val macro-F1 in 10 epochs",
         title="More scenes, higher macro-F1")
  out = save_figure(fig, HERE / "scaling.png")
  print(f"wrote {out}")


if __name__ == "__main__":
  main()
