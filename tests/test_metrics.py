"""KITTI-exact disparity metrics and pooled depth bins, against values computed by hand.

f * B = 100 px * m throughout, so Z = 100 / d.
"""

import json

import numpy as np
import pytest

from pipeline.geometry import MIN_DISPARITY
from pipeline.metrics import (
    DEFAULT_DEPTH_EDGES,
    MetricsAccumulator,
    d1_outliers,
    depth_bin_names,
)

FB = 100.0


def row(*values):
    """A 1 x N image."""
    return np.array([values], dtype=np.float32)


def all_valid(gt):
    return np.ones(gt.shape, dtype=bool)


def test_d1_rule_needs_both_3px_and_5_percent():
    true = np.array([100.0, 100.0, 100.0, 10.0, 10.0, 10.0, 100.0])
    error = np.array([4.0, 6.0, 5.0, 3.5, 3.0, -3.5, -6.0])
    # 4 < 5 % of 100; 6 > both; 5 is not > 5; 3.5 > 3 and > 0.5; 3 is not > 3; signs do not matter
    assert d1_outliers(error, true).tolist() == [False, True, False, True, False, True, True]


def test_single_image_disparity_metrics():
    gt = row(100, 100, 10, 10, 50)
    pred = row(104, 106, 13.5, 10.5, 51.5)  # errors 4, 6, 3.5, 0.5, 1.5
    valid = all_valid(gt)
    accumulator = MetricsAccumulator()
    accumulator.update(pred, gt, valid, None, FB)
    result = accumulator.result()
    assert result["d1"]["all"] == pytest.approx(40.0)  # 6 and 3.5 are outliers
    assert result["epe"]["all"] == pytest.approx(15.5 / 5)
    assert result["bad1"]["all"] == pytest.approx(80.0)
    assert result["bad2"]["all"] == pytest.approx(60.0)
    nothing_valid = MetricsAccumulator()
    nothing_valid.update(pred, gt, np.zeros_like(valid), None, FB)
    assert nothing_valid.result()["epe"]["all"] is None


def test_accumulator_pools_pixels_not_per_image_ratios():
    accumulator = MetricsAccumulator()
    # image A: one pixel, an outlier (error 6 at d 10) -> D1 100 %, EPE 6
    gt_a, pred_a = row(10), row(16)
    # image B: three pixels, error 1 each, no outlier -> D1 0 %, EPE 1
    gt_b, pred_b = row(20, 30, 40), row(21, 31, 41)
    accumulator.update(pred_a, gt_a, all_valid(gt_a), None, FB)
    accumulator.update(pred_b, gt_b, all_valid(gt_b), None, FB)
    result = accumulator.result()
    # per image: A's D1 is 100 % and B's 0 %, so a mean of ratios would say 50 %
    assert result["d1"]["all"] == pytest.approx(25.0)  # 1 outlier of 4 pixels
    assert result["epe"]["all"] == pytest.approx((6 + 3) / 4)  # not (6 + 1) / 2
    assert result["images"] == 2 and result["pixels"]["all"] == 4


def test_invalid_pixels_and_zero_ground_truth_are_not_counted():
    gt = row(10, 10, 0)
    pred = row(10, 30, 30)
    valid = np.array([[True, False, True]])  # a valid flag on d_gt = 0 does not count either
    accumulator = MetricsAccumulator()
    accumulator.update(pred, gt, valid, None, FB)
    result = accumulator.result()
    assert result["pixels"]["all"] == 1
    assert result["epe"]["all"] == 0.0 and result["d1"]["all"] == 0.0


def test_bin_names_from_edges():
    assert depth_bin_names(DEFAULT_DEPTH_EDGES) == [
        "0-10", "10-20", "20-30", "30-40", "40-50", "50-60", "60-70", "70-80", "80-inf"
    ]
    assert depth_bin_names((0, 2.5, 5)) == ["0-2.5", "2.5-5", "5-inf"]


def test_depth_bins_are_half_open_with_a_last_open_bin():
    # true depths 100 / d: 10 m (d 10) -> "10-20", 9.99 m -> "0-10", 80 m (d 1.25) -> "80-inf",
    # 79.9 m -> "70-80", 500 m -> "80-inf"
    gt = row(10.0, 100 / 9.99, 1.25, 100 / 79.9, 0.2)
    accumulator = MetricsAccumulator()
    accumulator.update(gt, gt, all_valid(gt), None, FB)
    pixels = accumulator.result()["depth_pixels"]
    assert pixels == {"0-10": 1, "10-20": 1, "20-30": 0, "30-40": 0, "40-50": 0, "50-60": 0,
                      "60-70": 0, "70-80": 1, "80-inf": 2}


def test_pixels_nearer_than_the_first_edge_are_in_no_bin():
    gt = row(50.0, 10.0)  # 2 m and 10 m
    accumulator = MetricsAccumulator(depth_edges=(5, 20))
    accumulator.update(gt, gt, all_valid(gt), None, FB)
    result = accumulator.result()
    assert result["depth_pixels"] == {"5-20": 1, "20-inf": 0}
    assert result["pixels"]["all"] == 2  # disparity metrics still count both


def test_depth_mean_median_relative_bias_and_fg_bg_split():
    # three pixels at 20 m (d 5): predicted d 4, 5, 6.25 -> Z 25, 20, 16 -> errors +5, 0, -4;
    # one pixel at 5 m (d 20) predicted at 4 m (d 25): error -1
    gt = row(5, 5, 5, 20)
    pred = row(4, 5, 6.25, 25)
    foreground = np.array([[True, False, False, True]])
    accumulator = MetricsAccumulator()
    accumulator.update(pred, gt, all_valid(gt), foreground, FB)
    result = accumulator.result()
    assert result["depth_epe"]["20-30"] == pytest.approx(3.0)  # (5 + 0 + 4) / 3
    assert result["depth_median"]["20-30"] == pytest.approx(4.0, rel=3e-3)
    assert result["depth_rel"]["20-30"] == pytest.approx(0.15)  # (0.25 + 0 + 0.2) / 3
    assert result["depth_bias"]["20-30"] == pytest.approx(1 / 3)  # (5 + 0 - 4) / 3
    assert result["depth_pixels"]["20-30"] == 3
    assert result["depth_epe"]["0-10"] == pytest.approx(1.0)
    assert result["depth_bias"]["0-10"] == pytest.approx(-1.0)
    assert result["depth_rel"]["0-10"] == pytest.approx(0.2)
    # foreground: the +5 m pixel at 20 m and the -1 m pixel at 5 m
    assert result["depth_epe_fg"]["20-30"] == pytest.approx(5.0)
    assert result["depth_bias_fg"]["0-10"] == pytest.approx(-1.0)
    assert result["depth_pixels_fg"]["20-30"] == 1
    # background: 0 and -4 at 20 m, nothing at 5 m
    assert result["depth_epe_bg"]["20-30"] == pytest.approx(2.0)
    assert result["depth_median_bg"]["20-30"] == pytest.approx(2.0, rel=3e-3)
    assert result["depth_bias_bg"]["20-30"] == pytest.approx(-2.0)
    assert result["depth_epe_bg"]["0-10"] is None
    assert result["depth_median_bg"]["0-10"] is None
    assert result["depth_epe"]["30-40"] is None
    assert result["depth_pixels_bg"]["0-10"] == 0
    assert result["pixels"] == {"all": 4, "fg": 2, "bg": 2}
    # disparity errors 1, 0, 1.25, 5: D1 only the last (5 > 3 and > 1); fg pixels 1 and 5
    assert result["d1"] == pytest.approx({"all": 25.0, "fg": 50.0, "bg": 0.0})
    assert result["epe"] == pytest.approx({"all": 7.25 / 4, "fg": 3.0, "bg": 0.625})
    # disparity EPE of each true-depth bin: errors 1, 0, 1.25 at 20 m, 5 at 5 m
    assert result["epe_by_depth"]["20-30"] == pytest.approx(2.25 / 3)
    assert result["epe_by_depth"]["0-10"] == pytest.approx(5.0)
    assert result["epe_by_depth_fg"]["20-30"] == pytest.approx(1.0)
    assert result["epe_by_depth_bg"]["20-30"] == pytest.approx(0.625)
    assert result["epe_by_depth"]["30-40"] is None


def test_predicted_depth_is_not_capped_only_the_disparity_clamped():
    gt = row(5.0)  # 20 m
    pred = row(0.0)  # clamped at MIN_DISPARITY: Z = 100 / 1e-3
    accumulator = MetricsAccumulator()
    accumulator.update(pred, gt, all_valid(gt), None, FB)
    assert accumulator.result()["depth_epe"]["20-30"] == pytest.approx(FB / MIN_DISPARITY - 20.0)


def test_streaming_median_is_within_the_documented_precision():
    rng = np.random.default_rng(0)
    gt = np.full((1, 2001), 5.0, dtype=np.float32)  # all at 20 m
    pred = (gt + rng.normal(0.0, 0.5, gt.shape)).astype(np.float32)
    accumulator = MetricsAccumulator()
    # split over two images: the histogram must add up across updates
    accumulator.update(pred[:, :1000], gt[:, :1000], all_valid(gt[:, :1000]), None, FB)
    accumulator.update(pred[:, 1000:], gt[:, 1000:], all_valid(gt[:, 1000:]), None, FB)
    exact = np.median(np.abs(FB / pred.astype(np.float64) - 20.0))
    assert accumulator.result()["depth_median"]["20-30"] == pytest.approx(exact, rel=2.5e-3)


def test_no_foreground_pixel_gives_none_and_json_without_nan():
    gt = row(10, 20)
    accumulator = MetricsAccumulator()
    accumulator.update(gt + 1, gt, all_valid(gt), np.zeros(gt.shape, dtype=bool), FB)
    result = accumulator.result()
    assert result["d1"]["fg"] is None and result["epe"]["fg"] is None
    assert result["bad1"]["fg"] is None and result["bad2"]["fg"] is None
    assert set(result["depth_epe_fg"].values()) == {None}
    assert result["pixels"] == {"all": 2, "fg": 0, "bg": 2}
    json.dumps(result, allow_nan=False)  # plain floats, ints and None only


def test_foreground_none_counts_in_all_only():
    accumulator = MetricsAccumulator()
    gt = row(10, 20)
    accumulator.update(gt, gt, all_valid(gt), None, FB)
    accumulator.update(gt, gt, all_valid(gt), np.array([[True, False]]), FB)
    result = accumulator.result()
    assert result["pixels"] == {"all": 4, "fg": 1, "bg": 1}


def test_empty_set_gives_none_everywhere():
    result = MetricsAccumulator().result()
    assert result["images"] == 0 and result["d1"] == {"all": None, "fg": None, "bg": None}
    assert set(result["depth_median"].values()) == {None}
    assert list(result) == [
        "d1", "epe", "bad1", "bad2",
        "depth_epe", "depth_epe_fg", "depth_epe_bg", "depth_median", "depth_median_fg",
        "depth_median_bg", "depth_rel", "depth_rel_fg", "depth_rel_bg", "depth_bias",
        "depth_bias_fg", "depth_bias_bg", "depth_pixels", "depth_pixels_fg", "depth_pixels_bg",
        "epe_by_depth", "epe_by_depth_fg", "epe_by_depth_bg", "pixels", "images",
    ]


@pytest.mark.parametrize(
    "make_call, message",
    [
        (lambda acc: acc.update(row(1, 2), row(1), all_valid(row(1)), None, FB), "same H x W"),
        (lambda acc: acc.update(row(1), row(1), all_valid(row(1)), np.ones((2, 2), bool), FB),
         "foreground"),
        (lambda acc: acc.update(row(1), row(1), all_valid(row(1)), None, 0.0), "focal_baseline"),
        (lambda acc: acc.update(row(np.nan), row(1), all_valid(row(1)), None, FB), "NaN"),
    ],
)
def test_bad_input_is_refused(make_call, message):
    with pytest.raises(ValueError, match=message):
        make_call(MetricsAccumulator())


@pytest.mark.parametrize("edges", [(), (10, 5), (-1, 10), (0, 10, 10)])
def test_bad_edges_are_refused(edges):
    with pytest.raises(ValueError, match="depth_edges"):
        MetricsAccumulator(depth_edges=edges)
