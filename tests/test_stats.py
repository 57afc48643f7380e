"""Pixel statistics (paper Table 1): fg/bg x near/far shares of the valid pixels."""

import json

import numpy as np
import pytest

from pipeline.cli import main as lrstereo
from pipeline.datasets import StereoSample, make_reader
from pipeline.datasets.synthetic import SynthConfig, render_dataset
from pipeline.io import read_disparity_png, read_label_png
from pipeline.pixel_statistics import pixel_statistics

FOCAL, BASELINE = 100.0, 0.5  # f * B = 50 px*m: 20 m is 2.5 px


def _sample(disparity, foreground, image_id="000000_10"):
    disparity = np.asarray(disparity, dtype=np.float32)
    image = np.zeros(disparity.shape + (3,), dtype=np.uint8)
    return StereoSample(image_id=image_id, left=image, right=image, disparity=disparity,
                        valid=disparity > 0, focal=FOCAL, baseline=BASELINE,
                        foreground=np.asarray(foreground, dtype=bool))


def test_hand_counted_sample():
    # Depths: 5 m (10 px), exactly 20 m (2.5 px, counts as near), 25 m (2 px), 50 m (1 px);
    # 0 = no ground truth, so the foreground pixel there is not counted.
    disparity = [[10.0, 2.5, 2.0, 0.0],
                 [1.0, 10.0, 10.0, 2.0]]
    foreground = [[True, False, True, True],
                  [False, False, True, False]]
    stats = pixel_statistics([_sample(disparity, foreground)])
    assert stats["counts"] == {"fg_near": 2, "fg_far": 1, "bg_near": 2, "bg_far": 2}
    assert stats["valid_pixels"] == 7 and stats["images"] == 1
    assert stats["percent"]["fg_near"] == pytest.approx(100 * 2 / 7)
    assert stats["percent"]["bg_far"] == pytest.approx(100 * 2 / 7)
    assert sum(stats["percent"].values()) == pytest.approx(100.0)
    assert stats["foreground_percent"] == pytest.approx(100 * 3 / 7)
    json.dumps(stats)  # JSON-serialisable


def test_counts_add_over_images_and_threshold_is_a_parameter():
    first = _sample([[10.0, 2.0]], [[True, False]], "000000_10")
    second = _sample([[1.0, 5.0]], [[True, True]], "000001_10")
    stats = pixel_statistics(iter([first, second]), near_far_depth=8.0)  # 8 m is 6.25 px
    assert stats["images"] == 2
    assert stats["counts"] == {"fg_near": 1, "fg_far": 2, "bg_near": 0, "bg_far": 1}
    assert sum(stats["percent"].values()) == pytest.approx(100.0)


def test_missing_foreground_and_empty_input_are_errors():
    sample = _sample([[10.0]], [[True]])
    sample.foreground = None
    with pytest.raises(ValueError, match="000000_10.*obj_map"):
        pixel_statistics([sample])
    with pytest.raises(ValueError, match="no images"):
        pixel_statistics([])


def test_stats_command_on_the_synthetic_benchmark(tmp_path):
    root = tmp_path / "synth"
    render_dataset(root, SynthConfig(num_images=2, seed=1, height=48, width=128, focal=150.0,
                                     baseline=2.6), progress=False)
    out = tmp_path / "stats" / "stats.json"
    assert lrstereo(["stats", "--root", str(root), "--out", str(out)]) == 0
    stats = json.loads(out.read_text())
    assert stats == json.loads(json.dumps(pixel_statistics(make_reader("kitti2015", root))))
    # Hand count from the raw files: obj_map > 0 is foreground, depth = f * B / d.
    expected = dict.fromkeys(("fg_near", "fg_far", "bg_near", "bg_far"), 0)
    for name in ("000000_10", "000001_10"):
        disparity = read_disparity_png(root / "disp_occ_0" / f"{name}.png")
        foreground = read_label_png(root / "obj_map" / f"{name}.png") > 0
        valid = disparity > 0
        near = 150.0 * 2.6 / np.where(valid, disparity, 1.0) <= 20.0
        expected["fg_near"] += int(np.sum(valid & foreground & near))
        expected["fg_far"] += int(np.sum(valid & foreground & ~near))
        expected["bg_near"] += int(np.sum(valid & ~foreground & near))
        expected["bg_far"] += int(np.sum(valid & ~foreground & ~near))
    assert stats["counts"] == expected
    assert stats["images"] == 2 and all(count > 0 for count in expected.values())
