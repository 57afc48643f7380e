"""The paper's ablations' figure: D1 against lambda."""

from __future__ import annotations

from pathlib import Path

from study.ablations.page import lambda_points
from study.ablations.plan import BASELINE
from study.figures import plt, save_figure
from study.layout import run_name
from study.runs import metrics_of


def draw_lambda_curve(study: dict, path: Path) -> bool:
    """The paper's ablations: D1 all/fg/bg against lambda (first seed), L_disp as a line."""
    points = lambda_points(study)
    if not points:
        return False
    base = metrics_of(study, run_name(BASELINE, 0))
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    for axis, group in zip(axes, ("all", "fg", "bg")):
        axis.plot([p[0] for p in points], [p[1]["d1"][group] for p in points], "o-",
                  label="L_disp + lambda fg/bg")
        if base:
            axis.axhline(base["d1"][group], color="red", linestyle=":", label="L_disp")
        axis.set_xlabel("lambda")
        axis.set_ylabel(f"D1 {group} (%)")
        axis.set_title(f"D1 {group}")
    axes[0].legend()
    return save_figure(fig, path)
