"""Write docs/RESULTS.md (and its figures) from the decisive study's metrics files.

    python scripts/decisive_report.py [--profile decisive] [--out docs/RESULTS.md]
    python scripts/decisive_report.py --mask-stats   # first: what each mask source marks

Reads results/ablation/<profile>/ as `scripts/ablation.py --parts decisive` writes it. The
numbers are study.decisive_analysis's, the words study.decisive_text's; this command draws the
figures into docs/figures/ and writes the report. It may run at any point of the study: the
report says how many runs have finished and uses those only.

--mask-stats writes results/ablation/<profile>/mask_sources.json: per mask source
(pipeline.engine.mask_sources), the share of pixels it marks and the true depth of those pixels over the
finetuning training pairs, from data/synth/kitti and data/masks/finetune.h5 (`dvc repro` makes
them); the report shows it when the file is there.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import cv2
import matplotlib
import numpy as np
import yaml

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt

from pipeline.datasets import make_reader
from pipeline.datasets.splits import read_split
from pipeline.engine.mask_sources import (
    DEPTH_MATCHED_SOURCES,
    MASK_SOURCES,
    DepthMatchedMasks,
    ShuffledMasks,
)
from pipeline.geometry import depth_from_disparity
from pipeline.masks.store import MaskStore
from study import decisive
from study.analysis import params_of, read_study
from study.decisive_analysis import (
    ALL_BINS,
    BASELINE,
    LABELS,
    bin_rows,
    compare,
    lambda_curve,
)
from study.decisive_text import CONTROL_MEASURES, Context, render
from study.experiments import LAMBDA_GRID, profile_overrides, results_folder

PROJECT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = PROJECT / "docs" / "RESULTS.md"
PROFILE = "decisive"
# the variants drawn against L_disp in the per-bin figure, and their colours
DRAWN = {"disp-depth": "tab:blue", "fgbg": "tab:green", "fgbg-oracle": "tab:purple",
         "fgbg-depth-matched-any": "tab:orange"}
FAR_DEPTH_M = 50.0
# the paper's network's training step against the study's model (bench/bench_study_model.py)
MODEL_COST = PROJECT / "bench" / "results" / "study_model.json"


def errorbars(axis, x, differences, colour, label, offset=0.0) -> None:
    """Relative changes (%) with their 95 % intervals at positions x (+ offset)."""
    xs, ys, low, high = [], [], [], []
    for position, d in zip(x, differences):
        if d is None or d.relative is None:
            continue
        xs.append(position + offset)
        ys.append(d.relative)
        ci = d.relative_interval or (d.relative, d.relative)
        low.append(d.relative - ci[0])
        high.append(ci[1] - d.relative)
    if xs:
        axis.errorbar(xs, ys, yerr=[low, high], fmt="o", color=colour, label=label, capsize=3,
                      markersize=4)


def draw_bins(study: dict, path: Path) -> bool:
    """Per-bin paired change against L_disp: depth and disparity error, all pixels and fg."""
    panels = (("depth", "depth EPE, all pixels"), ("depth_fg", "depth EPE, vehicles"),
              ("disparity", "disparity EPE, all pixels"),
              ("disparity_fg", "disparity EPE, vehicles"))
    drawn = {v: bin_rows(study, v) for v in DRAWN}
    if not any(drawn.values()):
        return False
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), sharex=True)
    x = np.arange(len(ALL_BINS))
    for axis, (field, title) in zip(axes.flat, panels):
        for k, (variant, rows) in enumerate(drawn.items()):
            if rows:
                errorbars(axis, x, [getattr(r, field) for r in rows], DRAWN[variant],
                          LABELS[variant], offset=(k - 1.5) * 0.15)
        axis.axhline(0, color="grey", linewidth=0.8)
        axis.set_title(f"{title}: change against L_disp (%)")
        axis.set_xticks(x, ALL_BINS, rotation=45)
    for axis in axes[1]:
        axis.set_xlabel("true depth (m)")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def draw_lambda(study: dict, path: Path) -> bool:
    """D1 all / fg / bg on the tuning split against lambda, with the reference variants."""
    curves = {label: lambda_curve(study, label) for label in ("D1 all", "D1 fg", "D1 bg")}
    if all(p is None for curve in curves.values() for p in curve.values()):
        return False
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for axis, (label, curve) in zip(axes, curves.items()):
        points = [(lam, curve[f"{lam:g}"]) for lam in LAMBDA_GRID if curve[f"{lam:g}"]]
        if points:
            axis.errorbar([lam for lam, _ in points], [p.mean for _, p in points],
                          yerr=interval_bars([p for _, p in points]), fmt="o-", capsize=3,
                          label="L_disp + lambda fg/bg")
        for reference, colour in (("disp", "red"), ("disp-depth", "tab:blue")):
            p = curve[reference]
            if p is None:
                continue
            axis.axhline(p.mean, color=colour, linestyle=":", label=LABELS[reference])
            if p.interval:
                axis.axhspan(*p.interval, color=colour, alpha=0.1)
        axis.set_xlabel("lambda")
        axis.set_ylabel(f"{label} (%)")
        axis.set_title(f"{label}, tuning split")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def interval_bars(points) -> list[list[float]]:
    return [[p.mean - (p.interval or (p.mean, p.mean))[0] for p in points],
            [(p.interval or (p.mean, p.mean))[1] - p.mean for p in points]]


def draw_controls(study: dict, path: Path) -> bool:
    """The fg/bg loss with each mask source, and the unsplit depth loss, against L_disp."""
    variants = ("fgbg", "fgbg-oracle", "fgbg-depth-matched-any", "disp-depth")
    changes = {v: [compare(study, v, BASELINE, label) for label in CONTROL_MEASURES]
               for v in variants}
    if all(d is None for ds in changes.values() for d in ds):
        return False
    fig, axis = plt.subplots(figsize=(12, 4))
    x = np.arange(len(CONTROL_MEASURES))
    colours = {"fgbg": "tab:green", "fgbg-oracle": "tab:purple", "fgbg-depth-matched-any": "tab:orange",
               "disp-depth": "tab:blue"}
    for k, variant in enumerate(variants):
        errorbars(axis, x, changes[variant], colours[variant], LABELS[variant],
                  offset=(k - 1.5) * 0.15)
    axis.axhline(0, color="grey", linewidth=0.8)
    axis.set_xticks(x, CONTROL_MEASURES, rotation=20)
    axis.set_ylabel("change against L_disp (%)")
    axis.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def draw_error_maps(folder: Path, path: Path) -> bool:
    """Each variant's error map of the first validation image (seeds 0, 0), one row each."""
    maps = []
    for variant in ("disp", *DRAWN):
        found = sorted((folder / decisive.main_name(variant, 0, 0)).glob("error_*.png"))
        if found:
            maps.append((LABELS[variant], cv2.imread(str(found[0]))[:, :, ::-1]))
    if not maps:
        return False
    fig, axes = plt.subplots(len(maps), 1, figsize=(8, 1.9 * len(maps)), squeeze=False)
    for axis, (label, image) in zip(axes[:, 0], maps):
        axis.imshow(image)
        axis.set_title(label, fontsize=9)
        axis.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def mask_source_stats(params: dict, seed: int = 0) -> dict:
    """Per mask source, over the finetuning training pairs: the share (%) of pixels each image's
    mask marks (mean, sd over images); of the marked pixels with ground truth, the true depth
    (median, share beyond 50 m); the share of the marked pixels on true vehicles (obj_map),
    against chance (the vehicles' share of all pixels with ground truth); the mean per-image
    IoU with obj_map; and the marked pixels with ground truth per pixel of the detector's mask
    with ground truth (1.0: as many, as the depth-matched sources aim for)."""
    data = params["data"]["finetune"]
    ids = read_split(PROJECT / data["train_split"])
    reader = make_reader(data["kind"], PROJECT / data["root"], ids=ids, **data["options"])
    store = MaskStore(PROJECT / "data" / "masks" / "finetune.h5")
    random_sources = {source: DepthMatchedMasks(store, reader, seed, source)
                      for source in DEPTH_MATCHED_SOURCES}
    random_sources["shuffled"] = ShuffledMasks(store, reader.ids, seed)
    per_source = {source: {"share": [], "depth": [], "on_vehicles": 0, "marked": 0, "iou": []}
                  for source in MASK_SOURCES}
    vehicle_pixels = truth_pixels = detector_marked = 0
    for image_id in reader.ids:
        sample = reader.load(image_id)
        vehicles = np.asarray(sample.foreground, dtype=bool)
        masks = {"detector": store.mask(image_id), "oracle": vehicles,
                 **{name: source.mask(image_id) for name, source in random_sources.items()}}
        has_depth = sample.valid & (sample.disparity > 0)
        vehicle_pixels += int((vehicles & has_depth).sum())
        truth_pixels += int(has_depth.sum())
        detector_marked += int((np.asarray(masks["detector"], dtype=bool) & has_depth).sum())
        for source, mask in masks.items():
            mask = np.asarray(mask, dtype=bool)
            record = per_source[source]
            record["share"].append(100.0 * mask.mean())
            marked = mask & has_depth
            record["depth"].append(depth_from_disparity(sample.disparity[marked],
                                                        sample.focal_baseline, 1.0))
            record["on_vehicles"] += int((marked & vehicles).sum())
            record["marked"] += int(marked.sum())
            union = (mask | vehicles).sum()
            record["iou"].append(float((mask & vehicles).sum() / union) if union else 1.0)
    sources = {}
    for source, record in per_source.items():
        depth = np.concatenate(record["depth"])
        sources[source] = {
            "share_mean": statistics.fmean(record["share"]),
            "share_sd": statistics.stdev(record["share"]),
            "depth_median": float(np.median(depth)) if depth.size else None,
            "depth_far_share": float(100.0 * (depth > FAR_DEPTH_M).mean()) if depth.size else None,
            "on_vehicles_share": 100.0 * record["on_vehicles"] / max(record["marked"], 1),
            "iou_with_vehicles": statistics.fmean(record["iou"]),
            "marked_per_detector_pixel": record["marked"] / max(detector_marked, 1),
        }
    return {"images": len(reader.ids), "random_seed": seed,
            "chance_on_vehicles_share": 100.0 * vehicle_pixels / max(truth_pixels, 1),
            "sources": sources}


def report(profile: str, out: Path, folder: Path | None = None) -> str:
    """The report's Markdown; draws its figures into figures/ next to `out`. `folder`: the
    study's metrics (default results/ablation/<profile>)."""
    folder = folder or results_folder(PROJECT, profile)
    study = read_study(folder)
    lam = decisive.chosen_lambda(folder)
    figures = {}
    figure_dir = out.parent / "figures"
    figure_dir.mkdir(parents=True, exist_ok=True)
    for name, draw in (("bins", lambda p: draw_bins(study, p)),
                       ("lambda", lambda p: draw_lambda(study, p)),
                       ("controls", lambda p: draw_controls(study, p)),
                       ("error_maps", lambda p: draw_error_maps(folder, p))):
        path = figure_dir / f"{profile}_{name}.png"
        if draw(path):
            figures[name] = path.relative_to(out.parent).as_posix()
    stats_file = folder / "mask_sources.json"
    context = Context(
        command=command_line(profile, out), profile=profile, params=params_of(study),
        planned=len(decisive.experiments(decisive.FIRST_ROUND, lam)), lam=lam, figures=figures,
        mask_stats=json.loads(stats_file.read_text()) if stats_file.is_file() else None,
        estimate=decisive.estimate(PROJECT, profile_overrides(PROJECT, profile), decisive.FIRST_ROUND),
        model_cost=json.loads(MODEL_COST.read_text()) if MODEL_COST.is_file() else None)
    return render(context, study)


def command_line(profile: str, out: Path) -> str:
    where = [] if out == DEFAULT_OUT else ["--out", out.relative_to(PROJECT).as_posix()
                                           if out.is_relative_to(PROJECT) else str(out)]
    return " ".join(["python scripts/decisive_report.py",
                     *([] if profile == PROFILE else ["--profile", profile]), *where])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default=PROFILE)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--mask-stats", action="store_true",
                        help="write the mask sources' statistics (needs the data), no report")
    args = parser.parse_args()
    try:
        profile_overrides(PROJECT, args.profile)
    except FileNotFoundError as missing:
        raise SystemExit(f"decisive_report: {missing}") from None
    if args.mask_stats:
        params = yaml.safe_load((PROJECT / "params.yaml").read_text())
        out = results_folder(PROJECT, args.profile) / "mask_sources.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(mask_source_stats(params), indent=2) + "\n")
        print(f"wrote {out.relative_to(PROJECT)}")
        return 0
    out = args.out.resolve()
    text = report(args.profile, out)
    out.write_text(text)
    print(f"wrote {out.relative_to(PROJECT) if out.is_relative_to(PROJECT) else out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
