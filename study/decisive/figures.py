"""The decisive study's figures: per-bin paired changes, the lambda curves on the tuning split,
the variants against L_disp and the error maps (numbers from study.decisive.findings)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from study.decisive.findings import (
    BASELINE,
    LABELS,
    SEMANTIC_MEASURES,
    bin_rows,
    compare,
    label_at,
    lambda_curve,
    variant_at,
)
from study.decisive.plan import SEMANTIC_VARIANTS, main_name
from study.figures import COLOURS, errorbars, interval_bars, plt, save_figure
from study.layout import LAMBDA_GRID, PAPER_LAMBDA
from study.measures import ALL_BINS


def draw_bins(study: dict, lam: float | None, path: Path) -> bool:
    """Per-bin paired changes of depth and disparity error, all pixels and vehicles: the mask
    sources at lambda 0.6 against the background-matched control, and the depth loss against
    L_disp."""
    panels = (("depth", "depth EPE, all pixels"), ("depth_fg", "depth EPE, vehicles"),
              ("disparity", "disparity EPE, all pixels"),
              ("disparity_fg", "disparity EPE, vehicles"))
    control = variant_at("fgbg-background-matched", PAPER_LAMBDA, lam)
    pairs = [(variant_at("fgbg", PAPER_LAMBDA, lam), control,
              f"detector - background-matched, lambda {PAPER_LAMBDA:g}"),
             (variant_at("fgbg-oracle", PAPER_LAMBDA, lam), control,
              f"oracle - background-matched, lambda {PAPER_LAMBDA:g}"),
             ("disp-depth", BASELINE, "L_disp + L_depth - L_disp")]
    drawn = [(label, bin_rows(study, variant, baseline)) for variant, baseline, label in pairs]
    if not any(rows for _, rows in drawn):
        return False
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), sharex=True)
    x = np.arange(len(ALL_BINS))
    for axis, (field, title) in zip(axes.flat, panels):
        for k, (label, rows) in enumerate(drawn):
            if rows:
                errorbars(axis, x, [getattr(r, field) for r in rows], COLOURS[k], label,
                           offset=(k - 1) * 0.2)
        axis.axhline(0, color="grey", linewidth=0.8)
        axis.set_title(f"{title}: change (%)")
        axis.set_xticks(x, ALL_BINS, rotation=45)
    for axis in axes[1]:
        axis.set_xlabel("true depth (m)")
    axes[0, 0].legend(fontsize=8)
    return save_figure(fig, path)


def draw_lambda(study: dict, path: Path) -> bool:
    """D1 all / fg / bg on the tuning split against lambda (interval over pretraining seeds),
    with the reference variants."""
    curves = {label: lambda_curve(study, label) for label in ("D1 all", "D1 fg", "D1 bg")}
    if all(p is None for curve in curves.values() for p in curve.values()):
        return False
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for axis, (label, curve) in zip(axes, curves.items()):
        points = [(lam, curve[f"{lam:g}"]) for lam in LAMBDA_GRID if curve[f"{lam:g}"]]
        if points:
            means = [p.mean for _, p in points]
            axis.errorbar([lam for lam, _ in points], means,
                          yerr=interval_bars(means, [p.by_seed for _, p in points]),
                          fmt="o-", capsize=3, label="L_disp + lambda fg/bg")
        for reference, colour in (("disp", "red"), ("disp-depth", "tab:blue")):
            p = curve[reference]
            if p is None:
                continue
            axis.axhline(p.mean, color=colour, linestyle=":", label=LABELS[reference])
        axis.set_xlabel("lambda")
        axis.set_ylabel(f"{label} (%)")
        axis.set_title(f"{label}, tuning split")
    axes[0].legend(fontsize=8)
    return save_figure(fig, path)


def draw_controls(study: dict, lam: float | None, path: Path) -> bool:
    """The fg/bg loss with each mask source at lambda 0.6, and the unsplit depth loss, against
    L_disp."""
    changes = {}
    for variant, at in [(v, PAPER_LAMBDA) for v in SEMANTIC_VARIANTS] + [("disp-depth", None)]:
        found = [compare(study, variant_at(variant, at, lam), BASELINE, label)
                 for label in SEMANTIC_MEASURES]
        changes[label_at(variant, at)] = [c.by_seed if c else None for c in found]
    if all(d is None for ds in changes.values() for d in ds):
        return False
    fig, axis = plt.subplots(figsize=(12, 4))
    x = np.arange(len(SEMANTIC_MEASURES))
    for k, (label, ds) in enumerate(changes.items()):
        errorbars(axis, x, ds, COLOURS[k], label, offset=(k - 1.5) * 0.15)
    axis.axhline(0, color="grey", linewidth=0.8)
    axis.set_xticks(x, SEMANTIC_MEASURES, rotation=20)
    axis.set_ylabel("change against L_disp (%)")
    axis.legend(fontsize=8)
    return save_figure(fig, path)


def draw_error_maps(folder: Path, lam: float | None, path: Path) -> bool:
    """The error maps of the first validation image (seeds 0, 0): L_disp, L_disp + L_depth and
    the mask sources at lambda 0.6."""
    rows = [("disp", LABELS["disp"]), ("disp-depth", LABELS["disp-depth"])] + [
        (variant_at(v, PAPER_LAMBDA, lam), label_at(v, PAPER_LAMBDA)) for v in SEMANTIC_VARIANTS]
    maps = []
    for variant, label in rows:
        found = sorted((folder / main_name(variant, 0, 0)).glob("error_*.png"))
        if found:
            maps.append((label, cv2.imread(str(found[0]))[:, :, ::-1]))
    if not maps:
        return False
    fig, axes = plt.subplots(len(maps), 1, figsize=(8, 1.9 * len(maps)), squeeze=False)
    for axis, (label, image) in zip(axes[:, 0], maps):
        axis.imshow(image)
        axis.set_title(label, fontsize=9)
        axis.axis("off")
    return save_figure(fig, path)
