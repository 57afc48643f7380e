"""Disparity and depth metrics, KITTI-exact, pooled over a whole evaluation set.

Disparity (px): EPE (mean |d_pred - d_gt|), D1 (KITTI's outlier rule, in %), bad-1 and bad-2
(% of pixels with error > 1 px, > 2 px). Depth (m): per bin of TRUE depth Z_gt = f * B / d_gt,
bins [lo, hi) from the edges plus a last bin [last edge, inf): mean and median absolute error,
mean relative error |Z_pred - Z_gt| / Z_gt, signed bias mean(Z_pred - Z_gt), pixel count, and
the disparity EPE (px) of the bin's pixels (`epe_by_depth`: beyond the last edge a depth error
is mostly 1 / d_pred's blow-up, the disparity error still says how close the match was).
The predicted depth is not capped: d_pred is only clamped at geometry.MIN_DISPARITY.

Every figure is pooled like the KITTI devkit: sums and counts over all pixels of the set, divided
once at the end, never a mean of per-image ratios. Each figure is given for all pixels, the
foreground (vehicles) and the background; a figure over no pixel is None, not NaN.

A pixel is evaluated where `valid` is True and d_gt > 0 (KITTI: 0 = no ground truth). The
prediction must be dense: KITTI's devkit fills missing (0) predictions by interpolation before
scoring, this module does not (a 0 counts as it is).
"""

from __future__ import annotations

import itertools

import numpy as np

from pipeline.geometry import MIN_DISPARITY, depth_from_disparity

# KITTI's D1 rule: a pixel is an outlier when its error exceeds BOTH thresholds.
D1_ABSOLUTE_THRESHOLD_PX = 3.0
D1_RELATIVE_THRESHOLD = 0.05

# bad-N: error > N px
BAD_THRESHOLDS_PX = {"bad1": 1.0, "bad2": 2.0}

DEFAULT_DEPTH_EDGES = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0)

GROUPS = ("all", "fg", "bg")

# The streaming median keeps a histogram of absolute depth errors: log-spaced bins, 1000 per
# decade over [1e-6, 1e6] m, plus one bin below and one above. Each middle value is placed by
# linear interpolation inside its bin, so the median is exact to within one bin width: 0.23 %
# relative (1e-6 m absolute below 1e-6 m; above 1e6 m it reads 1e6).
_MEDIAN_BINS_PER_DECADE = 1000
_MEDIAN_LOG10_RANGE = (-6, 6)
_MEDIAN_EDGES = np.concatenate([
    [0.0],
    np.logspace(
        _MEDIAN_LOG10_RANGE[0],
        _MEDIAN_LOG10_RANGE[1],
        (_MEDIAN_LOG10_RANGE[1] - _MEDIAN_LOG10_RANGE[0]) * _MEDIAN_BINS_PER_DECADE + 1,
    ),
    [np.inf],
])


def d1_outliers(error: np.ndarray, true_disparity: np.ndarray) -> np.ndarray:
    """KITTI's D1 rule: |error| > 3 px AND |error| > 5 % of the true disparity."""
    error = np.abs(error)
    return (error > D1_ABSOLUTE_THRESHOLD_PX) & (error > D1_RELATIVE_THRESHOLD * true_disparity)


def depth_bin_names(edges) -> list[str]:
    """Names of the depth bins: "0-10", ..., "70-80" for [lo, hi), then "80-inf"."""
    edges = [float(edge) for edge in edges]
    names = [f"{lo:g}-{hi:g}" for lo, hi in itertools.pairwise(edges)]
    return names + [f"{edges[-1]:g}-inf"]


def _check_edges(edges) -> tuple[float, ...]:
    edges = tuple(float(edge) for edge in edges)
    if not edges:
        raise ValueError("depth_edges is empty: give increasing depths in metres, e.g. 0,10,...,80")
    if edges[0] < 0 or any(hi <= lo for lo, hi in itertools.pairwise(edges)):
        raise ValueError(f"depth_edges must be >= 0 and strictly increasing, got {list(edges)}")
    return edges


def _ratio(numerator, count, scale: float = 1.0) -> float | None:
    return None if count == 0 else scale * float(numerator) / float(count)


def _histogram_value_at_rank(counts: np.ndarray, cumulative: np.ndarray, rank: int) -> float:
    """The rank-th smallest value (1-based), placed inside its bin by its order within it."""
    index = int(np.searchsorted(cumulative, rank))  # first bin whose cumulative count >= rank
    below = cumulative[index] - counts[index]
    fraction = (rank - below - 0.5) / counts[index]  # a bin's only value sits at its middle
    lo, hi = _MEDIAN_EDGES[index], _MEDIAN_EDGES[index + 1]
    if np.isinf(hi):  # beyond the last finite edge: the edge is all we know
        return float(lo)
    return float(lo + fraction * (hi - lo))


def _histogram_median(counts: np.ndarray) -> float | None:
    """Median of values given as counts in the _MEDIAN_EDGES bins (mean of the middle two)."""
    total = int(counts.sum())
    if total == 0:
        return None
    cumulative = np.cumsum(counts)
    middle_ranks = {(total + 1) // 2, total // 2 + 1}  # one rank when total is odd
    values = [_histogram_value_at_rank(counts, cumulative, rank) for rank in middle_ranks]
    return sum(values) / len(values)


class MetricsAccumulator:
    """Pooled disparity and depth metrics over a set of images, fed one image at a time.

    `update(pred, gt, valid, foreground, focal_baseline)` takes H x W arrays of one image
    (foreground may be None: that image's pixels count in "all" only) and f * B (px * m).
    `result()` returns the metrics dict of `lrstereo evaluate` (JSON-serialisable).
    """

    def __init__(self, depth_edges=DEFAULT_DEPTH_EDGES):
        self.depth_edges = _check_edges(depth_edges)
        self.bin_names = depth_bin_names(self.depth_edges)
        groups, bins = len(GROUPS), len(self.bin_names)
        self.images = 0
        # disparity sums per group
        self.pixels = np.zeros(groups, dtype=np.int64)
        self.abs_error_sum = np.zeros(groups, dtype=np.float64)
        self.outlier_counts = {
            name: np.zeros(groups, dtype=np.int64) for name in ("d1", *BAD_THRESHOLDS_PX)
        }
        # depth sums per group and depth bin
        self.depth_pixels = np.zeros((groups, bins), dtype=np.int64)
        self.depth_abs_sum = np.zeros((groups, bins), dtype=np.float64)
        self.depth_rel_sum = np.zeros((groups, bins), dtype=np.float64)
        self.depth_signed_sum = np.zeros((groups, bins), dtype=np.float64)
        self.disparity_abs_sum_by_depth = np.zeros((groups, bins), dtype=np.float64)
        self.depth_error_histogram = np.zeros(
            (groups, bins, len(_MEDIAN_EDGES) - 1), dtype=np.int64
        )

    def update(self, pred, gt, valid, foreground, focal_baseline: float) -> None:
        """Add one image: predicted and true disparity (px), valid and foreground masks."""
        pred = np.asarray(pred, dtype=np.float64)
        gt = np.asarray(gt, dtype=np.float64)
        valid = np.asarray(valid, dtype=bool)
        if pred.shape != gt.shape or valid.shape != gt.shape:
            raise ValueError(
                f"prediction {pred.shape}, ground truth {gt.shape} and valid mask {valid.shape} "
                "must have the same H x W shape"
            )
        if foreground is not None and np.shape(foreground) != gt.shape:
            raise ValueError(
                f"foreground mask {np.shape(foreground)} must have the ground truth's shape "
                f"{gt.shape}"
            )
        if not focal_baseline > 0:
            raise ValueError(f"focal_baseline must be > 0 (f * B in px * m), got {focal_baseline}")

        evaluated = valid & (gt > 0)
        if not np.all(np.isfinite(pred[evaluated])):
            raise ValueError("prediction holds NaN or infinite disparities at ground-truth pixels")
        self.images += 1

        # per-pixel quantities of the evaluated pixels only
        pred, gt = pred[evaluated], gt[evaluated]
        error = pred - gt
        outliers = {"d1": d1_outliers(error, gt)}
        for name, threshold in BAD_THRESHOLDS_PX.items():
            outliers[name] = np.abs(error) > threshold
        true_depth = depth_from_disparity(gt, focal_baseline, 1.0)
        predicted_depth = depth_from_disparity(pred, focal_baseline, 1.0, MIN_DISPARITY)
        depth_error = predicted_depth - true_depth
        # bin k holds edges[k] <= Z < edges[k+1]; the last holds Z >= edges[-1]; -1 is below
        depth_bin = np.searchsorted(self.depth_edges, true_depth, side="right") - 1
        median_bin = np.searchsorted(_MEDIAN_EDGES, np.abs(depth_error), side="right") - 1
        median_bin = np.minimum(median_bin, len(_MEDIAN_EDGES) - 2)  # |error| = inf: last bin

        is_fg = None if foreground is None else np.asarray(foreground, dtype=bool)[evaluated]
        selections = {"all": np.ones(gt.shape, dtype=bool)}
        if is_fg is not None:
            selections["fg"], selections["bg"] = is_fg, ~is_fg
        for group, selected in selections.items():
            g = GROUPS.index(group)
            self.pixels[g] += int(selected.sum())
            self.abs_error_sum[g] += float(np.abs(error[selected]).sum())
            for name, is_outlier in outliers.items():
                self.outlier_counts[name][g] += int(is_outlier[selected].sum())
            self._add_depth(g, depth_bin[selected], depth_error[selected],
                            true_depth[selected], median_bin[selected], error[selected])

    def _add_depth(self, group, depth_bin, depth_error, true_depth, median_bin,
                   disparity_error) -> None:
        binned = depth_bin >= 0  # pixels nearer than the first edge are in no bin
        depth_bin, depth_error = depth_bin[binned], depth_error[binned]
        true_depth, median_bin = true_depth[binned], median_bin[binned]
        disparity_error = disparity_error[binned]
        bins = len(self.bin_names)
        self.disparity_abs_sum_by_depth[group] += np.bincount(
            depth_bin, np.abs(disparity_error), minlength=bins)
        self.depth_pixels[group] += np.bincount(depth_bin, minlength=bins)
        self.depth_abs_sum[group] += np.bincount(depth_bin, np.abs(depth_error), minlength=bins)
        self.depth_rel_sum[group] += np.bincount(
            depth_bin, np.abs(depth_error) / true_depth, minlength=bins
        )
        self.depth_signed_sum[group] += np.bincount(depth_bin, depth_error, minlength=bins)
        histogram_size = self.depth_error_histogram.shape[2]
        flat = np.bincount(depth_bin * histogram_size + median_bin, minlength=bins * histogram_size)
        self.depth_error_histogram[group] += flat.reshape(bins, histogram_size)

    def result(self) -> dict:
        """The pooled metrics: D1/bad in %, EPE in px, depth in m; None where no pixel counts."""
        def per_group(values_of_group) -> dict:
            return {group: values_of_group(g) for g, group in enumerate(GROUPS)}

        metrics = {
            "d1": per_group(lambda g: _ratio(self.outlier_counts["d1"][g], self.pixels[g], 100.0)),
            "epe": per_group(lambda g: _ratio(self.abs_error_sum[g], self.pixels[g])),
        }
        for name in BAD_THRESHOLDS_PX:
            metrics[name] = per_group(
                lambda g, name=name: _ratio(self.outlier_counts[name][g], self.pixels[g], 100.0)
            )

        depth_figures = {
            "depth_epe": lambda g, b: _ratio(self.depth_abs_sum[g, b], self.depth_pixels[g, b]),
            "depth_median": lambda g, b: _histogram_median(self.depth_error_histogram[g, b]),
            "depth_rel": lambda g, b: _ratio(self.depth_rel_sum[g, b], self.depth_pixels[g, b]),
            "depth_bias": lambda g, b: _ratio(self.depth_signed_sum[g, b], self.depth_pixels[g, b]),
            "depth_pixels": lambda g, b: int(self.depth_pixels[g, b]),
            "epe_by_depth": lambda g, b: _ratio(self.disparity_abs_sum_by_depth[g, b],
                                                self.depth_pixels[g, b]),
        }
        for figure, value_of in depth_figures.items():
            for g, group in enumerate(GROUPS):
                key = figure if group == "all" else f"{figure}_{group}"
                metrics[key] = {name: value_of(g, b) for b, name in enumerate(self.bin_names)}

        metrics["pixels"] = {group: int(self.pixels[g]) for g, group in enumerate(GROUPS)}
        metrics["images"] = self.images
        return metrics
