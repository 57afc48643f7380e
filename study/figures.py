"""What the studies' figures share (matplotlib, files only): the one saver, the colours, and
paired changes drawn with their intervals. Each study draws its own in study/<name>/figures.py;
the default run's pictures are study.default_run's.

Each `draw_*` of a study writes a PNG and returns True, or returns False without writing when it
has no runs to draw yet.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # the figure modules take pyplot from here

plt.style.use("default")  # no matplotlibrc of the user: the same pixels everywhere
DPI = 100
PNG_METADATA = {"Software": None}  # no matplotlib version in the bytes (PNG has no date by default)
COLOURS = ("tab:blue", "tab:green", "tab:purple", "tab:orange", "tab:red", "tab:brown")


def save_figure(fig, path: Path, tight: bool = True) -> bool:
    """Write `fig` to `path` as a PNG that repeats byte for byte, close it; True."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if tight:
        fig.tight_layout()
    fig.savefig(path, dpi=DPI, metadata=PNG_METADATA)
    plt.close(fig)
    return True


def errorbars(axis, x, differences, colour, label, offset=0.0) -> None:
    """Relative changes (%) with their 95 % intervals at positions x (+ offset)."""
    xs, ys, low, high = [], [], [], []
    for position, d in zip(x, differences):
        if d is None or d.relative is None:
            continue
        xs.append(position + offset)
        ys.append(d.relative)
        bounds = d.relative_interval or (d.relative, d.relative)
        low.append(d.relative - bounds[0])
        high.append(bounds[1] - d.relative)
    if xs:
        axis.errorbar(xs, ys, yerr=[low, high], fmt="o", color=colour, label=label, capsize=3,
                      markersize=4)


def interval_bars(means, intervals) -> list[list[float]]:
    return [[m - (i or (m, m))[0] for m, i in zip(means, intervals)],
            [(i or (m, m))[1] - m for m, i in zip(means, intervals)]]
