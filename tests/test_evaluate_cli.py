"""`lrstereo evaluate` end to end on a tiny KITTI 2015 training layout written to tmp_path.

Two images of different sizes, f = 50 px, B = 2 m (f * B = 100, Z = 100 / d):

    000000_10 (2 x 3)   gt occ  10 20 50     gt noc  10 20 50     obj_map  1 0 0    pred  16 20 50
                              0  5 25             0  0 25                0 0 2           7  9 25
    000001_10 (2 x 2)   gt      10 10        obj_map 0 0                           pred  10 10
                              10 10                  0 0                                 10 11

Errors at ground-truth pixels: 6 (D1 outlier: > 3 and > 0.5), 0, 0, 4 (outlier, occluded only),
0 | 0, 0, 0, 1.
"""

import argparse
import json

import numpy as np
import pytest

from pipeline.commands import evaluate
from pipeline.datasets import make_reader
from pipeline.geometry import StereoCalibration
from pipeline.io import (
    CALIB_KEYS,
    write_calibration,
    write_disparity_png,
    write_image,
    write_label_png,
)
from pipeline.prediction_scoring import evaluate_prediction_folder

GROUND_TRUTH = {
    "000000_10": {
        "occ": [[10, 20, 50], [0, 5, 25]],
        "noc": [[10, 20, 50], [0, 0, 25]],
        "obj_map": [[1, 0, 0], [0, 0, 2]],
        "pred": [[16, 20, 50], [7, 9, 25]],
    },
    "000001_10": {
        "occ": [[10, 10], [10, 10]],
        "noc": [[10, 10], [10, 10]],
        "obj_map": [[0, 0], [0, 0]],
        "pred": [[10, 10], [10, 11]],
    },
}


def write_kitti_fixture(root):
    rng = np.random.default_rng(0)
    for image_id, arrays in GROUND_TRUTH.items():
        occ = np.array(arrays["occ"], dtype=np.float32)
        height, width = occ.shape
        for folder in ("image_2", "image_3"):
            write_image(root / folder / f"{image_id}.png",
                        rng.integers(0, 256, (height, width, 3), dtype=np.uint8))
        write_disparity_png(root / "disp_occ_0" / f"{image_id}.png", occ)
        noc = np.array(arrays["noc"], dtype=np.float32)
        write_disparity_png(root / "disp_noc_0" / f"{image_id}.png", noc)
        write_label_png(root / "obj_map" / f"{image_id}.png", np.array(arrays["obj_map"], np.uint8))
        write_calibration(root / "calib_cam_to_cam" / f"{image_id.split('_')[0]}.txt",
                          StereoCalibration(focal=50.0, baseline=2.0), *CALIB_KEYS["kitti2015"],
                          cx=width / 2, cy=height / 2)


def write_predictions(pred_dir):
    for image_id, arrays in GROUND_TRUTH.items():
        write_disparity_png(pred_dir / f"{image_id}.png", np.array(arrays["pred"], np.float32))


@pytest.fixture
def dataset(tmp_path):
    gt_dir, pred_dir = tmp_path / "training", tmp_path / "pred"
    write_kitti_fixture(gt_dir)
    write_predictions(pred_dir)
    return gt_dir, pred_dir


def run_cli(argv) -> int:
    """`lrstereo evaluate ARGV` through the command's own parser and run()."""
    parser = argparse.ArgumentParser(prog="lrstereo evaluate")
    evaluate.add_arguments(parser)
    return evaluate.run(parser.parse_args(argv))


def test_evaluate_all_pixels(dataset, tmp_path, capsys):
    gt_dir, pred_dir = dataset
    out = tmp_path / "results" / "metrics.json"
    assert run_cli(["--pred", str(pred_dir), "--gt", str(gt_dir), "--out", str(out)]) == 0
    metrics = json.loads(out.read_text())
    assert metrics["images"] == 2
    assert metrics["pixels"] == {"all": 9, "fg": 2, "bg": 7}
    assert metrics["d1"]["all"] == pytest.approx(100 * 2 / 9)
    assert metrics["d1"]["fg"] == pytest.approx(50.0)
    assert metrics["d1"]["bg"] == pytest.approx(100 * 1 / 7)
    assert metrics["epe"]["all"] == pytest.approx((6 + 4 + 1) / 9)
    # 10-20 m: Z 10 predicted 6.25 (d 16), and four pixels of image 1: 10, 10, 10, 100 / 11
    assert metrics["depth_epe"]["10-20"] == pytest.approx((3.75 + (10 - 100 / 11)) / 5)
    assert metrics["depth_pixels"]["10-20"] == 5
    assert metrics["depth_pixels"]["0-10"] == 3  # Z = 5, 2, 4 m
    assert list(metrics["depth_epe"]) == [
        "0-10", "10-20", "20-30", "30-40", "40-50", "50-60", "60-70", "70-80", "80-inf"
    ]
    # the file holds what the library function returns for the same set
    reader = make_reader("kitti2015", gt_dir)
    direct = evaluate_prediction_folder(pred_dir, reader, progress=False)
    assert metrics == json.loads(json.dumps(direct))
    printed = capsys.readouterr().out
    assert "D1" in printed and "22.222 %" in printed and str(out) in printed
    assert metrics["invalid_predictions"]["pixels"] == 0
    assert metrics["invalid_predictions"]["share"] == 0.0


def test_invalid_predictions_are_counted_reported_and_scored_as_zero(dataset, tmp_path, capsys):
    gt_dir, pred_dir = dataset
    pred = np.array(GROUND_TRUTH["000000_10"]["pred"], np.float32)
    pred[0, 1] = 0.0  # no prediction where the ground truth is 20 px
    pred[1, 0] = 0.0  # no prediction where there is no ground truth either: not counted
    write_disparity_png(pred_dir / "000000_10.png", pred)
    out = tmp_path / "metrics.json"
    assert run_cli(["--pred", str(pred_dir), "--gt", str(gt_dir), "--out", str(out)]) == 0
    metrics = json.loads(out.read_text())
    invalid = metrics["invalid_predictions"]
    assert invalid["pixels"] == 1
    assert invalid["share"] == pytest.approx(1 / 9)
    assert set(invalid) == {"pixels", "share"}  # numbers only: DVC metrics
    # the policy as stated: the 0 is scored as it is, an error of the full 20 px
    assert metrics["epe"]["all"] == pytest.approx((6 + 20 + 4 + 1) / 9)
    assert metrics["d1"]["all"] == pytest.approx(100 * 3 / 9)
    printed = capsys.readouterr().out
    assert "invalid predictions (PNG value 0): 1 of 9 scored pixels (11.111 %)" in printed
    assert "scored as disparity 0, not interpolated as in KITTI's devkit" in printed


def test_evaluate_non_occluded_split_and_bins(dataset, tmp_path):
    gt_dir, pred_dir = dataset
    out = tmp_path / "noc.json"
    assert run_cli(["--pred", str(pred_dir), "--gt", str(gt_dir), "--noc", "--out", str(out)]) == 0
    metrics = json.loads(out.read_text())
    assert metrics["pixels"] == {"all": 8, "fg": 2, "bg": 6}
    assert metrics["d1"] == pytest.approx({"all": 12.5, "fg": 50.0, "bg": 0.0})

    split = tmp_path / "one.txt"
    split.write_text("# only the second image\n000001_10\n")
    out = tmp_path / "split.json"
    argv = ["--pred", str(pred_dir), "--gt", str(gt_dir), "--split", str(split),
            "--bins", "0,15", "--out", str(out)]
    assert run_cli(argv) == 0
    metrics = json.loads(out.read_text())
    assert metrics["images"] == 1 and metrics["pixels"]["all"] == 4
    assert metrics["d1"]["all"] == 0.0 and metrics["d1"]["fg"] is None
    assert metrics["depth_pixels"] == {"0-15": 4, "15-inf": 0}


def test_missing_prediction_is_an_error_naming_the_file(dataset, tmp_path, capsys):
    gt_dir, pred_dir = dataset
    (pred_dir / "000001_10.png").unlink()
    out = tmp_path / "metrics.json"
    assert run_cli(["--pred", str(pred_dir), "--gt", str(gt_dir), "--out", str(out)]) == 1
    error = capsys.readouterr().err
    assert str(pred_dir / "000001_10.png") in error and "not found" in error
    assert not out.exists()


def test_wrong_size_prediction_is_an_error_naming_the_file(dataset, tmp_path, capsys):
    gt_dir, pred_dir = dataset
    write_disparity_png(pred_dir / "000001_10.png", np.full((3, 3), 10.0, np.float32))
    out = tmp_path / "metrics.json"
    assert run_cli(["--pred", str(pred_dir), "--gt", str(gt_dir), "--out", str(out)]) == 1
    error = capsys.readouterr().err
    assert str(pred_dir / "000001_10.png") in error and "3x3" in error and "2x2" in error
    assert not out.exists()


def test_bad_bins_and_missing_ground_truth_are_reported(dataset, tmp_path, capsys):
    gt_dir, pred_dir = dataset
    with pytest.raises(SystemExit):  # argparse refuses a non-numeric list
        run_cli(["--pred", str(pred_dir), "--gt", str(gt_dir), "--bins", "0,ten",
                 "--out", str(tmp_path / "x.json")])
    assert "comma-separated" in capsys.readouterr().err
    out = tmp_path / "metrics.json"
    assert run_cli(["--pred", str(pred_dir), "--gt", str(gt_dir), "--bins", "10,5",
                    "--out", str(out)]) == 1
    assert "depth_edges" in capsys.readouterr().err
    nowhere = tmp_path / "nowhere"
    assert run_cli(["--pred", str(pred_dir), "--gt", str(nowhere), "--out", str(out)]) == 1
    assert str(nowhere) in capsys.readouterr().err
