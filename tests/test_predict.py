"""Evaluation loop, `lrstereo predict` and the pictures of pipeline.viz, with a tiny PSMNet."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
from engine_train_helper import TINY_MODEL
from output_failure_helpers import STALLED_WRITE, full_disk_for, run_lrstereo
from process_helpers import kill_once_exists
from stage_scripts import load_stage

from pipeline.cli import main
from pipeline.datasets import make_reader
from pipeline.datasets.synthetic import SynthConfig, render_dataset
from pipeline.engine.model_evaluation import evaluate_model
from pipeline.engine.stereo_prediction import load_model
from pipeline.engine.trainer import seed_everything
from pipeline.engine.training_checkpoint import save_model
from pipeline.engine.training_config import build_model
from pipeline.geometry import MIN_DISPARITY
from pipeline.io import read_disparity_png, read_image, read_label_png, read_pfm, write_image
from pipeline.viz import colorize_disparity, disparity_error_map, read_ply

depth_bin_rows = load_stage("evaluate").depth_bin_rows  # the evaluate stage's plot rows

SYNTH = SynthConfig(num_images=2, seed=5, height=48, width=128)


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    render_dataset(root, SYNTH, progress=False)
    return root


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    seed_everything(0)
    path = tmp_path_factory.mktemp("model") / "model.pt"
    save_model(path, build_model(TINY_MODEL).state_dict(), TINY_MODEL)
    return path


def test_evaluate_model_writes_predictions_images_and_the_metrics(data_root, model_file, tmp_path):
    reader = make_reader("kitti2015", data_root)
    model, model_config = load_model(model_file)
    assert model_config == TINY_MODEL
    edges = (0, 10, 20, 40, 80)
    metrics = evaluate_model(model, reader, tmp_path, edges, "cpu", num_visualisations=1,
                             progress=False)

    assert {"d1", "epe", "bad1", "bad2", "depth_epe", "depth_epe_fg", "depth_epe_bg",
            "pixels", "images"} <= set(metrics)
    assert metrics["images"] == 2
    assert list(metrics["depth_epe"]) == ["0-10", "10-20", "20-40", "40-80", "80-inf"]
    # the metrics are those of the written PNGs: recompute EPE from the files by hand
    errors = []
    for sample in reader:
        prediction = read_disparity_png(tmp_path / "disp_0" / f"{sample.image_id}.png")
        assert prediction.shape == sample.disparity.shape
        evaluated = sample.valid & (sample.disparity > 0)
        errors.append(np.abs(prediction - sample.disparity)[evaluated])
    assert metrics["epe"]["all"] == pytest.approx(np.concatenate(errors).mean(), rel=1e-6)

    first = reader.ids[0]
    assert sorted(p.name for p in (tmp_path / "images").iterdir()) == [
        f"{first}_disparity.png", f"{first}_error.png", f"{first}_ground_truth.png"
    ]
    assert read_image(tmp_path / "images" / f"{first}_error.png").shape == (48, 128, 3)

    rows = depth_bin_rows(metrics)
    assert [row["bin"] for row in rows] == ["0-10", "10-20", "20-40", "40-80"]
    assert rows[1] == {"bin": "10-20", "all": metrics["depth_epe"]["10-20"],
                       "fg": metrics["depth_epe_fg"]["10-20"],
                       "bg": metrics["depth_epe_bg"]["10-20"]}
    assert depth_bin_rows(metrics, include_open_bin=True)[-1]["bin"] == "80-inf"


def test_predict_command_writes_every_output_at_the_input_size(data_root, model_file, tmp_path):
    # an odd size, not a multiple of 16: the prediction is padded and cropped back
    left = read_image(data_root / "image_2" / "000000_10.png")[:37, :101]
    right = read_image(data_root / "image_3" / "000000_10.png")[:37, :101]
    write_image(tmp_path / "left.png", left)
    write_image(tmp_path / "right.png", right)
    out = tmp_path / "out"
    focal, baseline = SYNTH.focal, SYNTH.baseline
    code = main(["predict", "--checkpoint", str(model_file), "--left", str(tmp_path / "left.png"),
                 "--right", str(tmp_path / "right.png"), "--out", str(out), "--focal", str(focal),
                 "--baseline", str(baseline), "--max-depth", "1000", "--device", "cpu"])
    assert code == 0

    disparity = read_disparity_png(out / "disparity.png")
    assert disparity.shape == (37, 101)
    assert read_image(out / "disparity_color.png").shape == (37, 101, 3)
    assert read_image(out / "depth_color.png").shape == (37, 101, 3)

    depth = np.load(out / "depth.npy")
    assert depth.shape == (37, 101) and depth.dtype == np.float32
    has_depth = depth > 0
    assert has_depth.any()
    # Z * d = f * B (d read back from the PNG is rounded to 1/256 px: compare where d >= 0.5)
    checked = has_depth & (disparity >= 0.5)
    assert checked.sum() > 0.5 * checked.size
    np.testing.assert_allclose(depth[checked] * disparity[checked], focal * baseline, rtol=0.01)
    assert np.all(disparity[~has_depth] <= MIN_DISPARITY + 1 / 256)
    depth_png = read_label_png(out / "depth.png")
    assert depth_png.dtype == np.uint16
    storable = has_depth & (depth < 255)
    np.testing.assert_allclose(depth_png[storable] / 256.0, depth[storable], atol=1 / 512 + 1e-6)

    points, colors = read_ply(out / "points.ply")
    shown = has_depth & (depth <= 1000)
    assert len(points) == int(shown.sum())
    np.testing.assert_allclose(points[:, 2], depth[shown], rtol=1e-6)
    np.testing.assert_array_equal(colors, left[shown])


def test_predict_without_calibration_writes_disparity_only(data_root, model_file, tmp_path):
    left, right = data_root / "image_2" / "000001_10.png", data_root / "image_3" / "000001_10.png"
    out = tmp_path / "out"
    assert main(["predict", "--checkpoint", str(model_file), "--left", str(left), "--right",
                 str(right), "--out", str(out), "--device", "cpu"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["disparity.png", "disparity_color.png"]
    assert read_disparity_png(out / "disparity.png").shape == (SYNTH.height, SYNTH.width)

    assert main(["predict", "--checkpoint", str(model_file), "--left", str(left), "--right",
                 str(right), "--out", str(out), "--focal", "300"]) == 2


def test_predict_refuses_a_pair_of_two_sizes_and_a_foreign_checkpoint(data_root, model_file,
                                                                      tmp_path, capsys):
    left = read_image(data_root / "image_2" / "000000_10.png")
    write_image(tmp_path / "small.png", left[:32, :64])
    code = main(["predict", "--checkpoint", str(model_file), "--left",
                 str(data_root / "image_2" / "000000_10.png"), "--right",
                 str(tmp_path / "small.png"), "--out", str(tmp_path / "out")])
    assert code == 1
    assert "small.png" in capsys.readouterr().err

    torch.save({"state_dict": build_model(TINY_MODEL).state_dict()}, tmp_path / "bare.pt")
    code = main(["predict", "--checkpoint", str(tmp_path / "bare.pt"), "--left",
                 str(data_root / "image_2" / "000000_10.png"), "--right",
                 str(data_root / "image_3" / "000000_10.png"), "--out", str(tmp_path / "out")])
    assert code == 1
    error = capsys.readouterr().err
    assert "model_config" in error and "--maxdisp" in error and "--align-corners" in error


def _predict(model_file, data_root, out, *options) -> int:
    left, right = data_root / "image_2" / "000000_10.png", data_root / "image_3" / "000000_10.png"
    return main(["predict", "--checkpoint", str(model_file), "--left", str(left), "--right",
                 str(right), "--out", str(out), "--device", "cpu", *options])


def _files_in(folder) -> dict:
    return {path.name: path.read_bytes() for path in sorted(folder.iterdir()) if path.is_file()}


def _one_error_line(capsys) -> str:
    error = capsys.readouterr().err
    assert "Traceback" not in error and len(error.strip().splitlines()) == 1, error
    return error


@pytest.mark.parametrize(("options", "named"), [
    (["--focal", "300", "--baseline", "-0.5"], "--baseline"),
    (["--focal", "300", "--baseline", "0"], "--baseline"),
    (["--focal", "300", "--baseline", "nan"], "--baseline"),
    (["--focal", "nan", "--baseline", "0.5"], "--focal"),
    (["--focal", "inf", "--baseline", "0.5"], "--focal"),
    (["--focal", "300", "--baseline", "0.5", "--max-depth", "0"], "--max-depth"),
    (["--focal", "300", "--baseline", "0.5", "--cx", "nan"], "--cx"),
])
def test_a_bad_argument_exits_1_naming_it_and_writes_nothing(data_root, model_file, tmp_path,
                                                               capsys, options, named):
    out = tmp_path / "out"
    assert _predict(model_file, data_root, out, *options) == 1
    assert named in _one_error_line(capsys)
    assert not out.exists() or not any(out.iterdir())


def test_arguments_are_checked_before_the_checkpoint_is_read(data_root, tmp_path, capsys):
    # an unreadable checkpoint and a bad baseline: the baseline is reported, nothing is loaded
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"not a checkpoint")
    assert _predict(broken, data_root, tmp_path / "out", "--focal", "300",
                    "--baseline", "-1") == 1
    assert "--baseline" in _one_error_line(capsys)


@pytest.mark.parametrize("content", [b"", b"\x80\x02 random bytes, not a checkpoint" * 20,
                                     None])
def test_predict_names_a_truncated_or_foreign_checkpoint(data_root, model_file, tmp_path,
                                                         capsys, content):
    checkpoint = tmp_path / "model.pt"
    data = model_file.read_bytes()
    checkpoint.write_bytes(data[: len(data) // 2] if content is None else content)
    out = tmp_path / "out"
    assert _predict(checkpoint, data_root, out) == 1
    error = _one_error_line(capsys)
    assert f"{checkpoint}: not a checkpoint of this project" in error
    assert "weights_only" not in error
    assert not out.exists() or not any(out.iterdir())


def test_an_output_name_taken_by_a_folder_is_refused_before_anything_is_written(
        data_root, model_file, tmp_path, capsys):
    out = tmp_path / "out"
    (out / "points.ply").mkdir(parents=True)
    assert _predict(model_file, data_root, out, "--focal", "300", "--baseline", "0.5") == 1
    assert str(out / "points.ply") in _one_error_line(capsys)
    assert sorted(path.name for path in out.iterdir()) == ["points.ply"]


def test_a_failing_write_leaves_the_previous_outputs_as_they_were(data_root, model_file, tmp_path,
                                                                  capsys):
    out = tmp_path / "out"
    assert _predict(model_file, data_root, out, "--focal", "300", "--baseline", "0.5") == 0
    before = _files_in(out)
    assert len(before) == 6
    # Make the last file's write fail for real: a folder where its temporary file would go.
    blocker = out / f".points.partial-{os.getpid()}.ply"
    blocker.mkdir()
    capsys.readouterr()
    assert _predict(model_file, data_root, out, "--focal", "150", "--baseline", "0.5") == 1
    assert str(out / "points.ply") in _one_error_line(capsys)
    # every file of the earlier set is untouched (no new depth.npy next to an old points.ply),
    # and no temporary file is left but the blocker
    assert _files_in(out) == before
    assert sorted(path.name for path in out.iterdir()) == sorted([*before, blocker.name])


def test_error_map_colours_follow_the_d1_rule():
    gt = np.array([[20.0, 20.0, 20.0, 0.0]])
    pred = np.array([[20.0, 20.9, 30.0, 5.0]])  # exact; 0.3 of D1's threshold; 3.3x; no gt
    colours = disparity_error_map(pred, gt)
    assert tuple(colours[0, 0]) == (49, 54, 149)  # the best band: dark blue
    assert tuple(colours[0, 1]) == (171, 217, 233)  # e = 0.3: light blue, below the threshold
    assert tuple(colours[0, 2]) == (253, 174, 97)  # e = 3.3: orange, a D1 outlier
    assert tuple(colours[0, 3]) == (0, 0, 0)  # no ground truth: black


def test_disparity_colours_black_for_invalid_white_for_the_maximum():
    colours = colorize_disparity(np.array([[0.0, np.nan, 10.0, 40.0]]), max_disparity=40.0)
    assert tuple(colours[0, 0]) == (0, 0, 0) and tuple(colours[0, 1]) == (0, 0, 0)
    assert tuple(colours[0, 3]) == (255, 255, 255)
    assert colours[0, 2].any()


# --- many pairs -----------------------------------------------------------------------------

PAIR_SIZES = {"a": (48, 128), "b": (37, 101), "c": (48, 128)}  # two sizes, mixed in one run


@pytest.fixture(scope="module")
def pair_folders(data_root, tmp_path_factory):
    """left/ and right/ holding a.png, b.png, c.png: crops of the synthetic pairs."""
    root = tmp_path_factory.mktemp("pairs")
    for index, (name, (height, width)) in enumerate(PAIR_SIZES.items()):
        image_id = f"{index % 2:06d}_10"
        for side, folder in (("left", "image_2"), ("right", "image_3")):
            image = read_image(data_root / folder / f"{image_id}.png")[:height, :width]
            write_image(root / side / f"{name}.png", image)
    return root / "left", root / "right"


def _predict_folders(model_file, pair_folders, out, *options) -> int:
    left_dir, right_dir = pair_folders
    return main(["predict", "--checkpoint", str(model_file), "--left-dir", str(left_dir),
                 "--right-dir", str(right_dir), "--out", str(out), "--device", "cpu", *options])


def _single_pair_disparity(model_file, left, right, out) -> np.ndarray:
    assert main(["predict", "--checkpoint", str(model_file), "--left", str(left), "--right",
                 str(right), "--out", str(out), "--device", "cpu"]) == 0
    return read_disparity_png(out / "disparity.png")


def _pfm_rows_as_stored(path) -> np.ndarray:
    """The PFM's float rows in file order, read without pipeline.io (which flips them)."""
    data = path.read_bytes()
    header, size, scale, body = data.split(b"\n", 3)
    width, height = (int(value) for value in size.split())
    assert header == b"Pf" and float(scale) < 0  # one channel, little-endian
    return np.frombuffer(body, dtype="<f4").reshape(height, width)


def test_a_folder_of_pairs_of_two_sizes_gives_kitti_and_middlebury_files(
        model_file, pair_folders, tmp_path, capsys):
    out = tmp_path / "out"
    assert _predict_folders(model_file, pair_folders, out, "--format", "kitti", "middlebury") == 0
    summary = capsys.readouterr().out
    assert "predicted 3 of 3 pairs" in summary and "seconds per pair: median" in summary

    left_dir, right_dir = pair_folders
    for name, size in PAIR_SIZES.items():
        kitti_png = read_label_png(out / "disp_0" / f"{name}.png")
        assert kitti_png.dtype == np.uint16 and kitti_png.shape == size
        pfm_path = out / "middlebury" / name / "disp0LRPSMNet.pfm"
        pfm = read_pfm(pfm_path)
        assert pfm.dtype == np.float32 and pfm.shape == size
        # PFM stores rows bottom-up: the file's first row is the image's last
        np.testing.assert_array_equal(_pfm_rows_as_stored(pfm_path)[0], pfm[-1])
        seconds = float((out / "middlebury" / name / "timeLRPSMNet.txt").read_text())
        assert 0 < seconds < 60

        single = _single_pair_disparity(model_file, left_dir / f"{name}.png",
                                        right_dir / f"{name}.png", tmp_path / f"single_{name}")
        np.testing.assert_allclose(kitti_png / 256.0, single, atol=1 / 256 + 1e-6)
        np.testing.assert_allclose(pfm, single, atol=1 / 256 + 1e-6)


def test_a_rerun_predicts_only_the_pair_whose_output_was_deleted(model_file, pair_folders,
                                                                 tmp_path, capsys):
    out = tmp_path / "out"
    assert _predict_folders(model_file, pair_folders, out, "--format", "kitti", "middlebury") == 0
    files = sorted(path for path in out.rglob("*") if path.is_file())
    assert len(files) == 9
    inodes = {path: path.stat().st_ino for path in files}  # a rewrite renames a new file in
    (out / "middlebury" / "b" / "timeLRPSMNet.txt").unlink()
    capsys.readouterr()

    assert _predict_folders(model_file, pair_folders, out, "--format", "kitti", "middlebury") == 0
    assert "predicted 1 of 3 pairs" in capsys.readouterr().out
    rewritten = sorted(path for path in files if not path.exists()
                       or path.stat().st_ino != inodes[path])
    assert rewritten == [out / "disp_0" / "b.png", out / "middlebury" / "b" / "disp0LRPSMNet.pfm",
                         out / "middlebury" / "b" / "timeLRPSMNet.txt"]
    assert not [path for path in out.rglob(".*")]  # no temporary file left

    assert _predict_folders(model_file, pair_folders, out, "--format", "kitti", "middlebury") == 0
    assert "nothing predicted" in capsys.readouterr().out


def test_a_kitti_root_with_calibration_gives_depth_and_points(data_root, model_file, tmp_path):
    out = tmp_path / "out"
    assert main(["predict", "--checkpoint", str(model_file), "--kitti-root", str(data_root),
                 "--out", str(out), "--format", "kitti", "depth", "color", "ply",
                 "--max-depth", "1000", "--device", "cpu"]) == 0
    # the synthetic calibration files: f, B, and the principal point (64, 4.32), not the centre
    focal, cx, cy = SYNTH.focal, 64.0, 4.32
    for image_id in ("000000_10", "000001_10"):
        disparity = read_disparity_png(out / "disp_0" / f"{image_id}.png")
        depth = np.load(out / "depth" / f"{image_id}.npy")
        assert depth.dtype == np.float32 and depth.shape == (SYNTH.height, SYNTH.width)
        checked = (depth > 0) & (disparity >= 0.5)
        assert checked.sum() > 0.5 * checked.size
        np.testing.assert_allclose(depth[checked] * disparity[checked],
                                   focal * SYNTH.baseline, rtol=0.01)
        assert read_label_png(out / "depth" / f"{image_id}.png").dtype == np.uint16
        assert read_image(out / "color" / f"{image_id}_depth.png").shape == depth.shape + (3,)
        points, _ = read_ply(out / "ply" / f"{image_id}.ply")
        rows, cols = np.nonzero((depth > 0) & (depth <= 1000))
        np.testing.assert_allclose(points[:, 0], (cols - cx) * depth[rows, cols] / focal,
                                   rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(points[:, 1], (rows - cy) * depth[rows, cols] / focal,
                                   rtol=1e-5, atol=1e-5)


def test_middlebury_scene_folders_by_glob_are_named_by_the_scene(data_root, model_file,
                                                                   tmp_path):
    # Middlebury / ETH3D: <scene>/im0.png and <scene>/im1.png; sorted order pairs them
    for scene, image_id in (("Adirondack", "000000_10"), ("Jadeplant", "000001_10")):
        write_image(tmp_path / "scenes" / scene / "im0.png",
                    read_image(data_root / "image_2" / f"{image_id}.png"))
        write_image(tmp_path / "scenes" / scene / "im1.png",
                    read_image(data_root / "image_3" / f"{image_id}.png"))
    out = tmp_path / "out"
    assert main(["predict", "--checkpoint", str(model_file),
                 "--left", str(tmp_path / "scenes" / "*" / "im0.png"),
                 "--right", str(tmp_path / "scenes" / "*" / "im1.png"), "--out", str(out),
                 "--format", "middlebury", "--method-name", "Mine", "--device", "cpu"]) == 0
    assert sorted(str(path.relative_to(out)) for path in out.rglob("*") if path.is_file()) == [
        "middlebury/Adirondack/disp0Mine.pfm", "middlebury/Adirondack/timeMine.txt",
        "middlebury/Jadeplant/disp0Mine.pfm", "middlebury/Jadeplant/timeMine.txt",
    ]


def _bad_inputs(root, data_root):
    """Folders and flags of inputs that cannot be paired; returns (options, named in error)."""
    write_image(root / "left" / "a.png", np.zeros((16, 16, 3), np.uint8))
    write_image(root / "left" / "b.png", np.zeros((16, 16, 3), np.uint8))
    write_image(root / "right" / "a.png", np.zeros((16, 16, 3), np.uint8))
    (root / "empty").mkdir()
    (root / "kitti" / "image_2").mkdir(parents=True)
    return {
        "unmatched names": (["--left-dir", str(root / "left"), "--right-dir",
                             str(root / "right")],
                            [str(root / "right"), "b.png", str(root / "left")]),
        "empty folder": (["--left-dir", str(root / "empty"), "--right-dir", str(root / "right")],
                         [str(root / "empty")]),
        "glob counts": (["--left", str(root / "left" / "*.png"), "--right",
                         str(root / "right" / "*.png")], ["matches 2 files", "matches 1"]),
        "KITTI root without image_3": (["--kitti-root", str(root / "kitti")],
                                       [str(root / "kitti"), "image_3"]),
        "KITTI calibration and flags": (["--kitti-root", str(data_root), "--focal", "300",
                                         "--baseline", "0.5"], ["calib_cam_to_cam"]),
        "depth without calibration": (["--left-dir", str(root / "right"), "--right-dir",
                                       str(root / "right"), "--format", "ply"], ["--focal"]),
    }


@pytest.mark.parametrize("case", ["unmatched names", "empty folder", "glob counts",
                                  "KITTI root without image_3", "KITTI calibration and flags",
                                  "depth without calibration"])
def test_pairs_that_cannot_be_matched_exit_1_naming_the_folder(data_root, model_file, tmp_path,
                                                               capsys, case):
    options, named = _bad_inputs(tmp_path, data_root)[case]
    out = tmp_path / "out"
    assert main(["predict", "--checkpoint", str(model_file), "--out", str(out),
                 "--device", "cpu", *options]) == 1
    error = _one_error_line(capsys)
    for text in named:
        assert text in error
    assert not out.exists()


def test_two_ways_of_giving_pairs_at_once_is_a_usage_error(model_file, pair_folders, tmp_path,
                                                           capsys):
    left_dir, right_dir = pair_folders
    assert main(["predict", "--checkpoint", str(model_file), "--left-dir", str(left_dir),
                 "--right-dir", str(right_dir), "--kitti-root", str(left_dir),
                 "--out", str(tmp_path / "out")]) == 2
    assert "one way" in _one_error_line(capsys)
    assert main(["predict", "--checkpoint", str(model_file), "--left-dir", str(left_dir),
                 "--out", str(tmp_path / "out")]) == 2


# --- writing: a full disk, a killed run, a folder name that is not UTF-8 ---------------------

def test_a_full_disk_is_one_line_and_writes_none_of_the_outputs(data_root, model_file, tmp_path,
                                                                capsys):
    out = tmp_path / "out"
    with full_disk_for(out / "points.ply"):  # the last file of the set meets the full disk
        assert _predict(model_file, data_root, out, "--focal", "300", "--baseline", "0.5") == 1
    assert list(out.iterdir()) == []  # none of the six files, and no temporary
    error = _one_error_line(capsys)
    assert f"cannot write {out / 'points.ply'}: No space left on device" in error




def test_the_temporary_of_a_killed_run_is_removed_by_the_next_run(model_file, pair_folders,
                                                                  tmp_path):
    out = tmp_path / "out"
    marker = tmp_path / "writing"
    writer = subprocess.Popen([sys.executable, "-c", STALLED_WRITE, str(out / "disp_0" / "a.png"),
                               str(marker)], stderr=subprocess.PIPE)
    kill_once_exists(writer, marker)
    assert [path.name for path in (out / "disp_0").iterdir()] == [f".a.partial-{writer.pid}.png"]
    assert _predict_folders(model_file, pair_folders, out) == 0
    assert sorted(path.name for path in (out / "disp_0").iterdir()) == ["a.png", "b.png", "c.png"]


def test_pairs_and_an_out_in_a_folder_named_with_a_non_utf8_byte(data_root, model_file, tmp_path):
    folder = tmp_path / os.fsdecode(b"caf\xe9")  # cv2.imread/imwrite crashed on such a name
    folder.mkdir()
    for side in ("image_2", "image_3"):
        shutil.copy(data_root / side / "000000_10.png", folder / f"{side}.png")
    result = run_lrstereo(["predict", "--checkpoint", str(model_file), "--left",
                           str(folder / "image_2.png"), "--right", str(folder / "image_3.png"),
                           "--out", str(folder / "out"), "--device", "cpu"])
    assert result.returncode == 0, result.stderr
    assert read_disparity_png(folder / "out" / "disparity.png").shape == (SYNTH.height,
                                                                          SYNTH.width)


def predict_modes(data_root) -> dict[str, list[str]]:
    """Every way `lrstereo predict` takes its pairs, over the rendered set."""
    left, right = data_root / "image_2", data_root / "image_3"
    return {"one pair": ["--left", str(left / "000000_10.png"), "--right",
                         str(right / "000000_10.png")],
            "two folders": ["--left-dir", str(left), "--right-dir", str(right)],
            "two globs": ["--left", str(left / "*.png"), "--right", str(right / "*.png")],
            "a KITTI root": ["--kitti-root", str(data_root)]}


@pytest.mark.parametrize("mode", ["one pair", "two folders", "two globs", "a KITTI root"])
def test_every_predict_mode_into_a_read_only_folder_is_one_line(data_root, model_file, tmp_path,
                                                                 mode):
    from output_failure_helpers import one_error_line, read_only_folder

    out = tmp_path / "out"
    out.mkdir()
    with read_only_folder(out):
        result = run_lrstereo(["predict", "--checkpoint", str(model_file),
                               *predict_modes(data_root)[mode], "--out", str(out)])
        assert list(out.iterdir()) == []
    assert result.returncode == 1
    line = one_error_line(result.stderr, "lrstereo predict")
    assert f"cannot write {out}" in line and "choose a folder" in line, line
