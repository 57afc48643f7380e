"""`lrstereo export`: a tiny PSMNet to ONNX, run with onnxruntime against PyTorch on a real pair."""

from __future__ import annotations

import contextlib
import io
import re
import sys

import numpy as np
import pytest
import torch
from output_failure_helpers import DISKS, one_error_line, run_lrstereo_on
from torch import nn

from pipeline.cli import main
from pipeline.datasets import make_reader
from pipeline.datasets.synthetic import SynthConfig, render_dataset
from pipeline.engine.stereo_prediction import load_model
from pipeline.engine.training_checkpoint import save_model
from pipeline.engine.training_config import ModelConfig, build_model
from pipeline.io import write_image
from pipeline.models.inference import predict_disparity
from pipeline.onnx_export import INSTALL_HINT, onnx_disparity, onnx_session, prepare_pair

pytest.importorskip("onnxruntime")  # CI installs the onnx extra (scripts/env.sh)

SYNTH = SynthConfig(num_images=1, height=64, width=160, focal=160, baseline=0.5, seed=0)
MODEL = ModelConfig(maxdisp=16, width=4, num_hourglasses=1)
# Largest |onnxruntime - PyTorch| disparity accepted here. Both are fp32 on the CPU and differ
# only in summation order (oneDNN against MLAS, Conv+BN fused by onnxruntime), ~1e-7 relative
# on the costs; the disparity, a softmax-weighted sum over the levels, moves by about the
# disparity range times that. Measured: 5e-5 px for this model on this pair; for the default
# network (width 8, maxdisp 128) trained 150 steps, 2.4e-4 px at 128x416 and 4.8e-4 px at
# 384x1248 (bench/results/onnx.json). 1e-3 px is 20x this pair's figure and 2x the largest
# measured anywhere; a wrong graph (traced sizes baked in) is off by 0.7 px and more.
TOLERANCE_PX = 1e-3


def calibrate_batch_norm(model: nn.Module, left: torch.Tensor, right: torch.Tensor) -> None:
    """Set every BatchNorm's running statistics from the pair, as training would.

    A freshly built PSMNet normalises with mean 0 and variance 1, so its activations grow layer
    by layer: the costs are huge, the softmax one-hot, and its disparity whole levels, which
    would hide errors of the regression. Statistics of real activations keep them at unit scale.
    The batch holds the pair in both orders: BatchNorm in training mode needs more than one
    value per channel, and at 64x160 the largest SPP branch pools down to 1x1.
    """
    for module in model.modules():
        if isinstance(module, nn.modules.batchnorm._BatchNorm):
            module.reset_running_stats()
            module.momentum = None  # a plain average over the batches seen: this one
    model.train()
    with torch.no_grad():
        model(torch.cat([left, right]), torch.cat([right, left]))
    model.eval()


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """(left path, right path, sample) of a rendered 64x160 pair, read by the KITTI reader."""
    root = tmp_path_factory.mktemp("synth")
    render_dataset(root, SYNTH, progress=False)
    sample = next(iter(make_reader("kitti2015", root)))
    left, right = root / "image_2" / f"{sample.image_id}.png", root / "image_3" / f"{sample.image_id}.png"
    assert left.is_file() and right.is_file()
    return left, right, sample


@pytest.fixture(scope="module")
def model_file(pair, tmp_path_factory):
    _, _, sample = pair
    torch.manual_seed(0)
    model = build_model(MODEL)
    left, right, _ = prepare_pair(sample.left, sample.right, SYNTH.height, SYNTH.width)
    calibrate_batch_norm(model, left, right)
    path = tmp_path_factory.mktemp("model") / "model.pt"
    save_model(path, model.state_dict(), MODEL)
    return path


@pytest.fixture(scope="module")
def exported(pair, model_file, tmp_path_factory):
    """The ONNX file `lrstereo export` writes for the model, checked on the pair; and its output."""
    left, right, _ = pair
    onnx_path = tmp_path_factory.mktemp("onnx") / "model.onnx"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main(["export", "--checkpoint", str(model_file), "--onnx", str(onnx_path),
                     "--left", str(left), "--right", str(right)])
    assert code == 0
    return onnx_path, printed.getvalue()


def test_export_reports_the_difference_on_the_pair_and_writes_the_documented_graph(exported):
    onnx_path, printed = exported
    reported = re.search(r"max \|onnxruntime - PyTorch\| = (\S+) px", printed)
    assert reported, printed
    assert float(reported.group(1)) <= TOLERANCE_PX
    # no size given: the pair's own size, already a multiple of 16
    assert "1x3x64x160" in printed
    assert sorted(p.name for p in onnx_path.parent.iterdir()) == ["model.onnx"]

    session = onnx_session(onnx_path)
    inputs = [(i.name, i.shape, i.type) for i in session.get_inputs()]
    assert inputs == [("left", [1, 3, 64, 160], "tensor(float)"),
                      ("right", [1, 3, 64, 160], "tensor(float)")]
    outputs = [(o.name, o.shape, o.type) for o in session.get_outputs()]
    assert outputs == [("disparity", [1, 64, 160], "tensor(float)")]


def test_the_graph_matches_the_pytorch_prediction_of_the_pair(exported, model_file, pair):
    _, _, sample = pair
    model, _ = load_model(model_file)
    expected = predict_disparity(model, sample.left, sample.right, torch.device("cpu"))

    left, right, top = prepare_pair(sample.left, sample.right, SYNTH.height, SYNTH.width)
    assert top == 0
    actual = onnx_disparity(onnx_session(exported[0]), left, right)[0]
    assert actual.dtype == np.float32
    assert np.abs(actual - expected).max() <= TOLERANCE_PX
    assert np.ptp(expected) > 1  # a disparity map, not a constant that would match anything


def test_a_smaller_pair_padded_as_documented_gives_the_prediction_of_lrstereo_predict(
        exported, model_file, pair):
    # predict pads an odd size to the next multiple of 16, here the export size, in the same way
    _, _, sample = pair
    left_rgb, right_rgb = sample.left[:57, :150], sample.right[:57, :150]
    model, _ = load_model(model_file)
    expected = predict_disparity(model, left_rgb, right_rgb, torch.device("cpu"))

    left, right, top = prepare_pair(left_rgb, right_rgb, SYNTH.height, SYNTH.width)
    assert top == 7
    actual = onnx_disparity(onnx_session(exported[0]), left, right)[0, top:, :150]
    assert actual.shape == expected.shape == (57, 150)
    assert np.abs(actual - expected).max() <= TOLERANCE_PX


def test_the_original_tar_exports_with_its_model_settings_given(model_file, pair, tmp_path,
                                                                 capsys):
    # the model's weights saved as the original's main.py saves them: no model_config
    left, right, sample = pair
    weights = torch.load(model_file, weights_only=True)["state_dict"]
    original_tar = tmp_path / "pretrained_tiny.tar"
    torch.save({"epoch": 10, "state_dict": {f"module.{key}": value
                                            for key, value in weights.items()}}, original_tar)
    onnx_path = tmp_path / "out" / "original.onnx"
    export = ["export", "--checkpoint", str(original_tar), "--onnx", str(onnx_path),
              "--left", str(left), "--right", str(right)]

    assert main(export) == 1
    error = capsys.readouterr().err
    assert "holds no 'model_config'" in error and "--maxdisp" in error and error.count("\n") == 1
    assert not onnx_path.exists()

    assert main(export + ["--maxdisp", "16", "--model-width", "4", "--num-hourglasses", "1",
                          "--no-align-corners"]) == 0
    model, _ = load_model(model_file)
    expected = predict_disparity(model, sample.left, sample.right, torch.device("cpu"))
    graph_left, graph_right, _ = prepare_pair(sample.left, sample.right, SYNTH.height, SYNTH.width)
    actual = onnx_disparity(onnx_session(onnx_path), graph_left, graph_right)[0]
    assert np.abs(actual - expected).max() <= TOLERANCE_PX


def test_a_dynamic_graph_is_refused_naming_why_and_nothing_is_written(model_file, pair,
                                                                      tmp_path, capsys):
    left, right, _ = pair
    onnx_path = tmp_path / "dynamic.onnx"
    code = main(["export", "--checkpoint", str(model_file), "--onnx", str(onnx_path), "--left",
                 str(left), "--right", str(right), "--dynamic"])
    assert code == 1
    error = capsys.readouterr().err
    assert error.startswith("lrstereo export: error: ") and error.count("\n") == 1
    assert "at 192x80" in error  # the second size checked, (64 + 16) x (160 + 32)
    assert "unfold" in error and "leave out --dynamic" in error
    assert f"{onnx_path} was not written" in error
    assert list(tmp_path.iterdir()) == []


def test_without_the_onnx_extra_the_command_says_how_to_install_it(monkeypatch, tmp_path,
                                                                   capsys):
    # None in sys.modules makes `import onnxruntime` raise ImportError, as when not installed
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    onnx_path = tmp_path / "model.onnx"
    # a checkpoint that does not exist: the missing extra is said before the model is read
    code = main(["export", "--checkpoint", str(tmp_path / "missing.pt"), "--onnx",
                 str(onnx_path), "--height", "64", "--width", "160"])
    assert code == 1
    error = capsys.readouterr().err
    assert "onnxruntime" in error and INSTALL_HINT in error
    assert not onnx_path.exists()


@pytest.mark.parametrize("flags, message", [
    (["--height", "100", "--width", "160"], "--height 100 is not a positive multiple of 16: use 112"),
    (["--height", "64"], "give --height and --width together"),
    (["--left", "{left}"], "give --left and --right together"),
    (["--left", "{left}", "--right", "{right}", "--height", "32", "--width", "160"],
     "larger than the export size 160x32: give --height 64 --width 160"),
    (["--left", "{left}", "--right", "{small}"], "give a rectified pair of one size"),
    (["--tolerance", "-1"], "--tolerance must be a number >= 0"),
])
def test_unusable_flags_are_named_and_nothing_is_written(flags, message, model_file, pair,
                                                         tmp_path, capsys):
    left, right, sample = pair
    write_image(tmp_path / "small.png", sample.left[:32, :64])
    names = {"left": left, "right": right, "small": tmp_path / "small.png"}
    onnx_path = tmp_path / "out" / "model.onnx"
    code = main(["export", "--checkpoint", str(model_file), "--onnx", str(onnx_path)]
                + [flag.format(**names) for flag in flags])
    assert code == 1
    assert message in capsys.readouterr().err
    assert not onnx_path.parent.exists()


@pytest.mark.parametrize("disk", DISKS)
def test_an_export_onto_a_disk_that_refuses_it_is_one_line(model_file, tmp_path, disk):
    folder = tmp_path / "onnx"
    folder.mkdir()
    onnx_path = folder / "model.onnx"
    result = run_lrstereo_on(disk, ["export", "--checkpoint", str(model_file), "--onnx",
                                    str(onnx_path), "--height", "64", "--width", "160"], onnx_path)
    assert result.returncode == 1
    line = one_error_line(result.stderr, "lrstereo export")
    assert line.startswith(f"lrstereo export: error: cannot write {onnx_path}: "), line
    assert [path.name for path in folder.iterdir()] == []  # no file, no temporary
