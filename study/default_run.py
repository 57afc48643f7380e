"""The default run's pictures for README, from the committed results (files only: no model,
no torch, no DVC); `python scripts/report.py default-run` writes them.

- default_run_sample.png: one validation image of the evaluate stage (results/evaluate/images/):
  the left image (from data/synth/kitti/image_2/, left out with a note when the data is absent),
  the ground-truth disparity, the finetuned model's predicted disparity and its error map.
- default_run_depth_bins.png: depth EPE (m) per 10 m depth bin, all / foreground / background
  pixels, from results/evaluate/depth_bins.json (the data of `dvc plots show`'s "Depth EPE per
  bin (m)"), with the pretrained model's values (results/evaluate/pretrained/metrics.json) beside
  it for contrast; the open "80-inf" bin is left out, as in depth_bins.json.

The PNGs repeat byte for byte (study.figures.save_figure) unless the results or matplotlib's
version changed.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from matplotlib.colors import BoundaryNorm, ListedColormap

from pipeline.viz import ERROR_BAND_COLOURS, ERROR_BAND_UPPER
from study.figures import plt, save_figure

SAMPLE, DEPTH_BINS = "default_run_sample.png", "default_run_depth_bins.png"


def read_rgb(path: Path) -> np.ndarray:
    return plt.imread(path)[..., :3]


def sample_figure(images: Path, left_dir: Path, metrics: dict, image_id: str, out: Path) -> None:
    """Left image, ground truth, prediction and error map of one image, one above the other."""
    panels = []
    left = left_dir / f"{image_id}.png"
    if left.is_file():
        panels.append(("Left image", read_rgb(left)))
    else:
        print(f"report: {left} is absent (no data/synth: run `dvc repro synth` or `dvc pull` to "
              "have it); the sample figure is drawn without the left image")
    panels += [
        ("Ground-truth disparity (KITTI colours: far dark, near yellow-white; black = no value)",
         read_rgb(images / f"{image_id}_ground_truth.png")),
        ("Predicted disparity, finetuned model (same colour scale as the ground truth)",
         read_rgb(images / f"{image_id}_disparity.png")),
        (("Error map: D1-normalised error e = min(|err| / 3 px, |err| / 5 % of d); "
          "black = no ground truth"),
         read_rgb(images / f"{image_id}_error.png")),
    ]
    height, width = panels[0][1].shape[:2]
    fig_width = 8.0
    panel_height = fig_width * 0.92 * height / width + 0.45  # image plus its title
    legend_height = 0.95
    fig = plt.figure(figsize=(fig_width, panel_height * len(panels) + legend_height + 0.5))
    total = fig.get_figheight()
    top = total - 0.5
    for title, image in panels:
        bottom = top - panel_height
        ax = fig.add_axes([0.04, bottom / total, 0.92, (panel_height - 0.45) / total])
        ax.imshow(image, interpolation="nearest")
        ax.set_title(title, fontsize=9)
        ax.set_axis_off()
        top = bottom
    # the error bands' legend: e <= 1 is an inlier under KITTI's D1 rule
    colours = ERROR_BAND_COLOURS / 255.0
    edges = np.arange(len(colours) + 1)
    cax = fig.add_axes([0.14, 0.5 / total, 0.72, 0.16 / total])
    cbar = fig.colorbar(plt.cm.ScalarMappable(norm=BoundaryNorm(edges, len(colours)),
                                              cmap=ListedColormap(colours)),
                        cax=cax, orientation="horizontal", boundaries=edges)
    labels = ["0"] + [f"{u:g}" if u >= 1 else f"1/{round(1 / u)}" for u in ERROR_BAND_UPPER[:-1]]
    cbar.set_ticks(edges[:-1], labels=labels, fontsize=8)
    cbar.set_label("normalised error e (> 1: a D1 outlier)", fontsize=8)
    d1, epe = metrics["d1"]["all"], metrics["epe"]["all"]
    fig.suptitle(f"Default run, validation image {image_id}  (all {metrics['images']} validation "
                 f"images: D1 {d1:.2f} %, EPE {epe:.2f} px)", fontsize=10, y=1 - 0.15 / total)
    save_figure(fig, out, tight=False)


def depth_bins_figure(rows: list[dict], pretrained: dict | None, out: Path) -> None:
    """Depth EPE per bin for all / fg / bg pixels, finetuned solid, pretrained dashed."""
    bins = [row["bin"] for row in rows]
    x = np.arange(len(bins))
    groups = [("all", "all pixels", "black", ""), ("fg", "foreground (objects)", "tab:red", "_fg"),
              ("bg", "background", "tab:blue", "_bg")]

    def values(seq):
        return np.array([math.nan if v is None else v for v in seq], dtype=float)

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for key, label, colour, _ in groups:
        ax.plot(x, values(row[key] for row in rows), color=colour, marker="o",
                label=f"finetuned, {label}")
    for key, label, colour, suffix in groups if pretrained is not None else []:
        per_bin = pretrained[f"depth_epe{suffix}"]
        ax.plot(x, values(per_bin.get(name) for name in bins), color=colour, marker="o",
                markersize=3, linestyle="--", alpha=0.55, label=f"pretrained, {label}")
    ax.set_xticks(x, bins)
    ax.set_xlabel("ground-truth depth bin (m)")
    ax.set_ylabel("depth EPE (m)")
    ax.set_title("Default run: depth error per 10 m bin, validation split"
                 + (" (finetuned vs pretrained)" if pretrained is not None else ""), fontsize=11)
    ax.grid(True, alpha=0.3)
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8, ncol=2 if pretrained is not None else 1, loc="upper left")
    save_figure(fig, out)


def write_figures(results: Path, left_images: Path, out: Path, sample: str | None = None,
                  pretrained: bool = True) -> list[Path]:
    """Both pictures of the evaluate stage's `results` into the folder `out`; ValueError naming
    what is missing."""
    images = results / "images"
    ids = sorted(p.name.removesuffix("_disparity.png") for p in images.glob("*_disparity.png"))
    if not ids:
        raise ValueError(f"no *_disparity.png in {images}: run the evaluate stage first")
    image_id = sample or ids[0]
    if image_id not in ids:
        raise ValueError(f"no image {image_id} in {images}; there are: {', '.join(ids)}")
    metrics = json.loads((results / "metrics.json").read_text())
    sample_figure(images, left_images, metrics, image_id, out / SAMPLE)
    rows = json.loads((results / "depth_bins.json").read_text())
    pretrained_path = results / "pretrained/metrics.json"
    pretrained_metrics = None
    if pretrained and pretrained_path.is_file():
        pretrained_metrics = json.loads(pretrained_path.read_text())
    depth_bins_figure(rows, pretrained_metrics, out / DEPTH_BINS)
    return [out / SAMPLE, out / DEPTH_BINS]
