"""Val macro-F1 of the frames-only `configs/gpu.py` model against the number of training
scenes (session 13): reads the metrics.jsonl files kept under experiments/gpu/ and writes
experiments/gpu/session13/scaling.png.

  python experiments/plot_scaling.py
"""

import json
import pathlib

from jaxnav.training.plots import plt, save_figure

GPU = pathlib.Path(__file__).resolve().parent / "gpu"
RUNS = {  # label: (metrics.jsonl, train scenes); 10 epochs each, batch 256, bf16
    "1,000 episodes (session 11, seed 0)": (GPU / "session11/dagger_seeds/dagger_seed0/metrics.jsonl", 697),
    "4,000 episodes": (GPU / "session13/scaling_4000/metrics.jsonl", 2788),
    "8,000 episodes": (GPU / "session13/scaling_8000/metrics.jsonl", 5569),
}


def main():
  fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 3.8))
  best = []
  for label, (path, scenes) in RUNS.items():
    epochs = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    f1 = [e["val/macro_f1"] for e in epochs]
    ax.plot([e["epoch"] for e in epochs], f1, marker="o", label=f"{label}: {scenes} train scenes")
    best.append((scenes, max(f1)))
  ax.axhline(0.80, color="gray", ls="--", lw=1, label="issue 3's CPU target (0.80)")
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
  out = save_figure(fig, GPU / "session13" / "scaling.png")
  print(f"wrote {out}")


if __name__ == "__main__":
  main()
