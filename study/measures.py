"""The one registry of measures: what a report can say of a run, as functions of its metrics.

A run's metrics are its evaluate.json (`lrstereo evaluate`, the evaluate stage): D1, EPE and
bad-N for all / fg / bg pixels, and per 10 m bin of true depth the depth error, the disparity
error, the signed depth bias and the pixel count, for all pixels and per group ("depth_epe",
"depth_epe_fg", "epe_by_depth", "depth_pixels_bg", ...). Ranges of bins are pooled weighted by
their pixel counts. Every report (study.ablations.page, study.decisive.page,
study.precision.page, the two-run comparison) names its measures from MEASURES, so a label
means the same thing on every page.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

BINS = ("0-10", "10-20", "20-30", "30-40", "40-50", "50-60", "60-70", "70-80")
BEYOND = "80-inf"
ALL_BINS = (*BINS, BEYOND)
# pooled ranges: near, middle, far, and the longest range the paper bins
NEAR = ("0-10", "10-20")
MIDDLE = ("20-30", "30-40", "40-50")
FAR = ("50-60", "60-70", "70-80")
LONG = ("60-70", "70-80")


def group_key(figure: str, group: str) -> str:
    """evaluate.json's key of a per-bin figure for a pixel group: depth_epe, depth_epe_fg, ..."""
    return figure if group == "all" else f"{figure}_{group}"


def pooled(metrics: dict, figure: str, bins, group: str = "all") -> float | None:
    """A per-bin mean (depth_epe, depth_bias, epe_by_depth, ...) of `group`'s pixels pooled
    over `bins`, weighted by their pixel counts; None when they hold no pixel (or a bin with
    pixels has no value)."""
    counts = metrics[group_key("depth_pixels", group)]
    values = metrics[group_key(figure, group)]
    total = sum(counts[b] for b in bins)
    if total == 0 or any(values[b] is None for b in bins if counts[b]):
        return None
    return sum(values[b] * counts[b] for b in bins if counts[b]) / total


@dataclass(frozen=True)
class Measure:
    """One number of a run: its function of the metrics, its unit, and whether it is signed
    (a bias: nearer to zero is better, and a relative change of it means nothing)."""

    of: Callable[[dict], float | None]
    unit: str
    signed: bool = False

    @property
    def difference_unit(self) -> str:
        """The unit of a difference of two values: D1's % become percentage points."""
        return "points" if self.unit == "%" else self.unit


def _pooled(figure: str, bins, group: str = "all", unit: str = "m", signed: bool = False):
    return Measure(lambda m: pooled(m, figure, bins, group), unit, signed)


def _scalar(key: str, group: str, unit: str) -> Measure:
    return Measure(lambda m: m[key][group], unit)


MEASURES: dict[str, Measure] = {
    "D1 all": _scalar("d1", "all", "%"),
    "D1 fg": _scalar("d1", "fg", "%"),
    "D1 bg": _scalar("d1", "bg", "%"),
    "EPE all": _scalar("epe", "all", "px"),
    "EPE fg": _scalar("epe", "fg", "px"),
    "EPE bg": _scalar("epe", "bg", "px"),
    "depth EPE 0-20 m": _pooled("depth_epe", NEAR),
    "depth EPE 20-50 m": _pooled("depth_epe", MIDDLE),
    "depth EPE 50-80 m": _pooled("depth_epe", FAR),
    "depth EPE 60-80 m": _pooled("depth_epe", LONG),
    "depth EPE 50-80 m, fg": _pooled("depth_epe", FAR, "fg"),
    "depth EPE 60-80 m, fg": _pooled("depth_epe", LONG, "fg"),
    "depth bias 50-80 m": _pooled("depth_bias", FAR, signed=True),
    "depth EPE > 80 m": _pooled("depth_epe", (BEYOND,)),
    "depth bias > 80 m": _pooled("depth_bias", (BEYOND,), signed=True),
    "disparity EPE 50-80 m, fg": _pooled("epe_by_depth", FAR, "fg", unit="px"),
    "disparity EPE 60-80 m": _pooled("epe_by_depth", LONG, unit="px"),
    "disparity EPE > 80 m": _pooled("epe_by_depth", (BEYOND,), unit="px"),
}


def depth_bin_measure(bin_name: str, figure: str = "depth_epe", group: str = "all") -> Measure:
    """One bin's figure of one pixel group (depth EPE in m, or epe_by_depth in px)."""
    return _pooled(figure, (bin_name,), group, unit="px" if figure == "epe_by_depth" else "m")


def labelled(label: str) -> str:
    """'D1 fg (%)': a label with its unit, for table headers."""
    return f"{label} ({MEASURES[label].unit})"
