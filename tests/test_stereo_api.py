"""The Python API (pipeline.stereo): the same numbers and files as `lrstereo predict`, depth,
point clouds, the original PSMNet's .tar with its settings given (API and CLI), and the README's
example run as it is.

A tiny PSMNet (random weights) saved twice: as our model.pt, and as the original release saves
a checkpoint ({'epoch', 'state_dict', 'train_loss'} of an nn.DataParallel model: "module."
keys, no model_config). Images: one pair of the synthetic benchmark, as PNG files.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from engine_train_helper import TINY_MODEL
from torch import nn

from pipeline.cli import main
from pipeline.datasets.synthetic import SynthConfig, render_dataset
from pipeline.engine.prediction_inputs import PredictionInputError
from pipeline.engine.prediction_outputs import PredictionArgumentError
from pipeline.engine.trainer import seed_everything
from pipeline.engine.training_checkpoint import save_model
from pipeline.engine.training_config import build_model
from pipeline.geometry import MIN_DISPARITY
from pipeline.io import read_disparity_png, read_image, read_pfm, write_image
from pipeline.stereo import (
    CheckpointError,
    ModelSettingsError,
    StereoModel,
    StereoPrediction,
    UserError,
)
from pipeline.viz import colorize_depth, colorize_disparity, read_ply

PROJECT = Path(__file__).resolve().parents[1]
SYNTH = SynthConfig(num_images=1, seed=3, height=48, width=128)
FOCAL, BASELINE = SYNTH.focal, SYNTH.baseline
# TINY_MODEL (maxdisp 32, width 8, one hourglass, align_corners False) as lrstereo predict's flags
TINY_FLAGS = ["--maxdisp", "32", "--model-width", "8", "--num-hourglasses", "1", "--no-align-corners"]
TINY_SETTINGS = {"maxdisp": 32, "width": 8, "num_hourglasses": 1, "align_corners": False}
CPU_FP32 = ["--device", "cpu", "--precision", "fp32"]


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """(left.png, right.png) of a synthetic pair, also as left/scene.png and right/scene.png."""
    root = tmp_path_factory.mktemp("pair")
    render_dataset(root / "synth", SYNTH, progress=False)
    paths = []
    for side, folder in (("left", "image_2"), ("right", "image_3")):
        image = read_image(root / "synth" / folder / "000000_10.png")
        write_image(root / f"{side}.png", image)
        write_image(root / side / "scene.png", image)
        paths.append(root / f"{side}.png")
    return tuple(paths)


@pytest.fixture(scope="module")
def network():
    seed_everything(0)
    return build_model(TINY_MODEL)


@pytest.fixture(scope="module")
def model_file(network, tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "model.pt"
    save_model(path, network.state_dict(), TINY_MODEL)
    return path


@pytest.fixture(scope="module")
def original_tar(network, tmp_path_factory):
    """The same weights saved as the original's main.py / finetune.py save them."""
    path = tmp_path_factory.mktemp("original") / "pretrained_tiny.tar"
    torch.save({"epoch": 10, "state_dict": nn.DataParallel(network).state_dict(),
                "train_loss": 0.5}, path)
    return path


@pytest.fixture(scope="module")
def model(model_file):
    return StereoModel.load(model_file, device="cpu", precision="fp32")


def _files_in(folder) -> dict:
    return {path.name: path.read_bytes() for path in sorted(Path(folder).iterdir())}


def _one_error_line(capsys) -> str:
    error = capsys.readouterr().err
    assert "Traceback" not in error and len(error.strip().splitlines()) == 1, error
    return error


def test_the_api_gives_what_lrstereo_predict_writes(model, model_file, pair, tmp_path):
    left, right = pair
    prediction = model.predict(left, right, focal=FOCAL, baseline=BASELINE)
    assert isinstance(prediction, StereoPrediction)

    # the one-pair form: the same six files, byte for byte
    cli_out = tmp_path / "cli"
    assert main(["predict", "--checkpoint", str(model_file), "--left", str(left), "--right",
                 str(right), "--out", str(cli_out), "--focal", str(FOCAL), "--baseline",
                 str(BASELINE), *CPU_FP32]) == 0
    paths = prediction.save(tmp_path / "api")
    assert sorted(path.name for path in paths.values()) == sorted(_files_in(cli_out))
    assert _files_in(tmp_path / "api") == _files_in(cli_out)

    # the many-pairs form: float disparity (PFM), depth and point cloud, exactly
    batch_out = tmp_path / "batch"
    assert main(["predict", "--checkpoint", str(model_file), "--left-dir", str(left.parent / "left"),
                 "--right-dir", str(right.parent / "right"), "--out", str(batch_out),
                 "--format", "middlebury", "depth", "color", "ply", "--focal", str(FOCAL),
                 "--baseline", str(BASELINE), *CPU_FP32]) == 0
    np.testing.assert_array_equal(read_pfm(batch_out / "middlebury" / "scene" /
                                           "disp0LRPSMNet.pfm"), prediction.disparity)
    np.testing.assert_array_equal(np.load(batch_out / "depth" / "scene.npy"), prediction.depth)
    np.testing.assert_array_equal(read_image(batch_out / "color" / "scene_disparity.png"),
                                  prediction.colored_disparity)
    np.testing.assert_array_equal(read_image(batch_out / "color" / "scene_depth.png"),
                                  prediction.colored_depth())
    points, colors = read_ply(batch_out / "ply" / "scene.ply")
    expected_points, expected_colors = prediction.point_cloud()
    np.testing.assert_array_equal(points, expected_points)
    np.testing.assert_array_equal(colors, expected_colors)


def test_depth_is_f_b_over_d_and_the_point_cloud_has_one_point_per_pixel_with_depth(model, pair):
    left, right = pair
    left_rgb, right_rgb = read_image(left), read_image(right)
    prediction = model.predict(left_rgb, right_rgb, focal=FOCAL, baseline=BASELINE)
    # arrays and files give the one prediction
    np.testing.assert_array_equal(prediction.disparity, model.predict(left, right).disparity)

    disparity, depth = prediction.disparity, prediction.depth
    assert disparity.shape == depth.shape == (SYNTH.height, SYNTH.width)
    assert disparity.dtype == depth.dtype == np.float32
    positive = disparity > MIN_DISPARITY
    assert positive.mean() > 0.5
    np.testing.assert_allclose(depth[positive], FOCAL * BASELINE / disparity[positive], rtol=1e-6)
    assert np.all(depth[~positive] == 0)

    colored = prediction.colored_disparity
    assert colored.shape == (SYNTH.height, SYNTH.width, 3) and colored.dtype == np.uint8
    np.testing.assert_array_equal(colored, colorize_disparity(disparity))
    np.testing.assert_array_equal(prediction.colored_depth(50.0), colorize_depth(depth, 50.0))

    points, colors = prediction.point_cloud(max_depth=1000.0)
    shown = (depth > 0) & (depth <= 1000.0)
    assert points.shape == colors.shape == (int(shown.sum()), 3)
    assert points.dtype == np.float32 and colors.dtype == np.uint8
    rows, cols = np.nonzero(shown)
    np.testing.assert_allclose(points[:, 2], depth[shown], rtol=1e-6)
    # the principal point defaults to the image centre
    np.testing.assert_allclose(points[:, 0], (cols - (SYNTH.width - 1) / 2) * depth[shown] / FOCAL,
                               rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(colors, left_rgb[shown])
    assert len(prediction.point_cloud(max_depth=5.0)[0]) < len(points)

    given = model.predict(left_rgb, right_rgb, focal=FOCAL, baseline=BASELINE, cx=10.0, cy=2.0)
    points, _ = given.point_cloud(max_depth=1000.0)
    np.testing.assert_allclose(points[:, 1], (rows - 2.0) * depth[shown] / FOCAL,
                               rtol=1e-5, atol=1e-5)

    without = model.predict(left_rgb, right_rgb)
    assert without.depth is None
    with pytest.raises(UserError, match="focal length and baseline"):
        without.point_cloud()


def test_the_original_tar_loads_with_its_settings_given(model, original_tar, pair):
    left, right = pair
    loaded = StereoModel.load(original_tar, device="cpu", precision="fp32", **TINY_SETTINGS)
    assert loaded.config == TINY_MODEL
    np.testing.assert_array_equal(loaded.predict(left, right).disparity,
                                  model.predict(left, right).disparity)
    assert "maxdisp=32" in repr(loaded) and "precision='fp32'" in repr(loaded)


def test_the_original_tar_without_its_settings_is_refused_naming_the_flags(original_tar):
    with pytest.raises(CheckpointError) as refused:
        StereoModel.load(original_tar, device="cpu")
    message = str(refused.value)
    assert message.startswith(f"{original_tar}: holds no 'model_config'") and "\n" not in message
    assert "--maxdisp" in message and "--align-corners/--no-align-corners" in message
    with pytest.raises(CheckpointError, match="align_corners") as refused:
        StereoModel.load(original_tar, device="cpu", maxdisp=32)
    assert "--maxdisp" not in str(refused.value)
    # width, hourglasses left at the original's (32, 3): the tensors do not fit, and the error
    # says what they show and the flags that give it
    with pytest.raises(CheckpointError) as refused:
        StereoModel.load(original_tar, device="cpu", maxdisp=32, align_corners=False)
    assert str(refused.value) == (
        f"{original_tar}: its tensors are of width 8 and num_hourglasses 1, but the model was "
        "built with width 32, num_hourglasses 3 (width and num_hourglasses: the original's, by "
        "default): give --model-width 8 --num-hourglasses 1")
    with pytest.raises(CheckpointError, match="give --variant stackhourglass$"):
        StereoModel.load(original_tar, device="cpu", maxdisp=32, align_corners=False, width=8,
                         num_hourglasses=1, variant="basic")


def test_settings_given_with_a_model_pt_must_agree_with_the_file(model_file):
    assert StereoModel.load(model_file, device="cpu", maxdisp=32, width=8).config == TINY_MODEL
    with pytest.raises(ModelSettingsError, match=r"records its model settings \(maxdisp 32\), "
                                                 r"but maxdisp 192 \(--maxdisp\) was given"):
        StereoModel.load(model_file, device="cpu", maxdisp=192)
    with pytest.raises(ModelSettingsError, match=r"maxdisp 64 \(--maxdisp\) and align_corners "
                                                 r"True \(--align-corners\) were given"):
        StereoModel.load(model_file, device="cpu", maxdisp=64, align_corners=True)


@pytest.mark.parametrize(("call", "named"), [
    (lambda tar, model, rgb: StereoModel.load(tar, "cpu", maxdisp="32", align_corners=False),
     "maxdisp (--maxdisp) must be a int"),
    (lambda tar, model, rgb: StereoModel.load(tar, "cpu", maxdisp=30, align_corners=False),
     "multiple of 16"),
    (lambda tar, model, rgb: StereoModel.load(tar, device="tpu"), "device 'tpu' is unknown"),
    (lambda tar, model, rgb: StereoModel.load(tar, "cpu", precision="fp16"), "fp16"),
    (lambda tar, model, rgb: model.predict(rgb.astype(np.float32), rgb), "left image array"),
    (lambda tar, model, rgb: model.predict(rgb[..., 0], rgb[..., 0]), "H x W x 3 uint8"),
    (lambda tar, model, rgb: model.predict(rgb, rgb[:, :-1]), "right image is 127x48"),
    (lambda tar, model, rgb: model.predict(rgb, rgb, focal=700.0), "--baseline"),
    (lambda tar, model, rgb: model.predict(rgb, rgb, focal=700.0, baseline=-1.0), "baseline"),
])
def test_unusable_arguments_raise_a_user_error_naming_them(original_tar, model, pair, call,
                                                            named):
    with pytest.raises(UserError) as refused:
        call(original_tar, model, read_image(pair[0]))
    assert named in str(refused.value) and "\n" not in str(refused.value)


def test_lrstereo_predict_runs_the_original_tar_with_the_settings_as_flags(
        model_file, original_tar, pair, tmp_path, capsys):
    left, right = pair
    one_pair = ["--left", str(left), "--right", str(right), *CPU_FP32]
    assert main(["predict", "--checkpoint", str(model_file), *one_pair,
                 "--out", str(tmp_path / "ours")]) == 0
    assert main(["predict", "--checkpoint", str(original_tar), *TINY_FLAGS, *one_pair,
                 "--out", str(tmp_path / "tar")]) == 0
    assert _files_in(tmp_path / "tar") == _files_in(tmp_path / "ours")

    # many pairs too
    assert main(["predict", "--checkpoint", str(original_tar), *TINY_FLAGS, *CPU_FP32,
                 "--left-dir", str(left.parent / "left"), "--right-dir",
                 str(right.parent / "right"), "--out", str(tmp_path / "batch")]) == 0
    np.testing.assert_array_equal(read_disparity_png(tmp_path / "batch" / "disp_0" / "scene.png"),
                                  read_disparity_png(tmp_path / "ours" / "disparity.png"))
    capsys.readouterr()

    # without the settings: one line naming the file and the flags, nothing written
    assert main(["predict", "--checkpoint", str(original_tar), *one_pair,
                 "--out", str(tmp_path / "refused")]) == 1
    error = _one_error_line(capsys)
    assert str(original_tar) in error and "--maxdisp" in error and "--align-corners" in error
    assert not (tmp_path / "refused").exists()

    # a flag that a model.pt contradicts, and one it agrees with
    assert main(["predict", "--checkpoint", str(model_file), "--maxdisp", "64", *one_pair,
                 "--out", str(tmp_path / "contradicted")]) == 1
    error = _one_error_line(capsys)
    assert str(model_file) in error and "maxdisp 32" in error and "--maxdisp" in error
    assert main(["predict", "--checkpoint", str(model_file), "--maxdisp", "32",
                 "--no-align-corners", *one_pair, "--out", str(tmp_path / "agreed")]) == 0
    assert _files_in(tmp_path / "agreed") == _files_in(tmp_path / "ours")

    # a setting the network cannot be built with
    assert main(["predict", "--checkpoint", str(original_tar), "--maxdisp", "30",
                 "--align-corners", *one_pair, "--out", str(tmp_path / "unbuildable")]) == 1
    assert "--maxdisp" in _one_error_line(capsys)


def _readme_example() -> str:
    """The one ```python block of README.md's "Depth from Python" section (any heading level)."""
    text = (PROJECT / "README.md").read_text()
    heading = re.search(r"^#+ Depth from Python\s*$", text, re.MULTILINE)
    assert heading, "README.md has no 'Depth from Python' section"
    section = text[heading.end():]
    next_heading = re.search(r"^#+ ", section, re.MULTILINE)
    section = section[:next_heading.start()] if next_heading else section
    blocks = re.findall(r"^```python\n(.*?)^```", section, re.MULTILINE | re.DOTALL)
    assert len(blocks) == 1, blocks
    return blocks[0]


def test_the_readme_example_runs_as_it_is(model_file, pair, tmp_path):
    example = _readme_example()
    shutil.copy(model_file, tmp_path / "model.pt")
    shutil.copy(pair[0], tmp_path / "left.png")
    shutil.copy(pair[1], tmp_path / "right.png")
    result = subprocess.run([sys.executable, "-c", example], cwd=tmp_path, capture_output=True,
                            text=True, timeout=600, check=False)
    assert result.returncode == 0, result.stderr
    assert f"({SYNTH.height}, {SYNTH.width})" in result.stdout
    assert sorted(path.name for path in (tmp_path / "out").iterdir()) == [
        "depth.npy", "depth.png", "depth_color.png", "disparity.png", "disparity_color.png",
        "points.ply"]


def test_importing_pipeline_loads_neither_the_api_nor_torch():
    # the DVC stages' import closures stay small: pipeline/__init__.py imports nothing
    script = "import sys, pipeline; print(sorted({'torch', 'pipeline.stereo'} & set(sys.modules)))"
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                            check=True)
    assert result.stdout.strip() == "[]"


def test_a_pair_the_model_cannot_see_and_wrong_types_are_refused_in_one_line(model_file):
    model = StereoModel.load(model_file, device="cpu")  # maxdisp 32
    rng = np.random.default_rng(0)

    def pair(height, width):
        return [rng.integers(0, 255, (height, width, 3), dtype=np.uint8) for _ in range(2)]

    for height, width in ((1, 1), (16, 16), (15, 64), (48, 32)):
        with pytest.raises(PredictionInputError, match=rf"the pair is {width} x {height} px: "
                           r"this model \(maxdisp 32\) needs at least 33 x 16"):
            model.predict(*pair(height, width))
    assert model.predict(*pair(16, 33)).disparity.shape == (16, 33)  # the least it takes
    left, right = pair(48, 64)
    with pytest.raises(PredictionInputError, match="the left image is a list: give an image"):
        model.predict(left.tolist(), right)
    with pytest.raises(PredictionArgumentError, match=r"the focal length \(--focal, px\) must "
                                                      "be a number, got str '360'"):
        model.predict(left, right, focal="360", baseline=0.5)
