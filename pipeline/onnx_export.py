"""Export a trained PSMNet to ONNX and check the export against PyTorch with onnxruntime.

The graph is the network's forward pass alone (PSMNet.forward in eval mode), at one fixed size:

    inputs  left, right  float32 (1, 3, H, W): RGB scaled to [0, 1], then normalised per channel
                         with the ImageNet mean (0.485, 0.456, 0.406) and std (0.229, 0.224,
                         0.225), as pipeline.models.inference.normalize_image does; H and W
                         are the export size, multiples of 16
    output  disparity    float32 (1, H, W): the left image's disparity in px, 0 .. maxdisp - 1

Normalisation and padding stay outside the graph, with the caller (`prepare_pair` does both).
A fixed-size graph takes images of exactly one size, so a smaller image has to be padded
anyway, and the padding has to come after normalisation: zeros added at the top and on the
right of the normalised images, as pipeline.models.inference.predict_full_image pads (zero is
the mean colour, and columns on the right never stand in for a match); the caller cuts the
prediction back to the image (rows top.., columns ..width).

Exporter: torch.onnx.export(dynamo=True), i.e. torch.export plus onnxscript. The TorchScript
exporter (dynamo=False) fails on the cost volume's `unfold` even at a fixed size ("ONNX export
of operator Unfold, input size not accessible").

A graph for any H and W (`dynamic=True`) exports without error but computes wrong results at
any size other than the traced one, for two reasons in the network (pipeline/models):
- the cost volume (cost_volume.build_concat_cost_volume) cuts the shifted right features with
  `unfold(size=W/4)`; onnxscript's aten::unfold takes the window size as a constant, so the
  traced W/4 is baked in and other widths give the wrong number of disparity levels;
- the SPP branches pool with a window clamped to the feature size (feature_extraction.
  ClampedAvgPool2d, min(64, H/4) ...): ONNX AveragePool's kernel_shape is a constant, so for
  inputs below 256 px on a side the traced window is baked in too.
`export_onnx` therefore checks a dynamic graph at a second size as well and refuses it
(DynamicExportError) when that check fails: today it always does, and a fixed size is the way.

onnx, onnxruntime and onnxscript are the optional `onnx` extra; they are imported inside the
functions, so that importing this module (and `lrstereo`) never needs them.
"""

from __future__ import annotations

import importlib
import warnings
from pathlib import Path

import numpy as np
import torch

from pipeline.errors import UserError
from pipeline.models.inference import normalize_image
from pipeline.models.psmnet import STACKHOURGLASS_SIZE_MULTIPLE
from pipeline.output_files import write_file

INPUT_NAMES = ("left", "right")
OUTPUT_NAME = "disparity"
# The default opset of torch 2.14's dynamo exporter; pinned so that a torch upgrade does not
# change the file silently. onnxruntime >= 1.17 runs it.
ONNX_OPSET = 20
# What the exporter needs (onnxscript: the dynamo exporter's translation) and the check runs on.
ONNX_MODULES = ("onnx", "onnxscript", "onnxruntime")
INSTALL_HINT = "install the onnx extra: pip install -e '.[onnx]'"
# Default for the largest |ONNX - PyTorch| disparity (px) an export may show on its check pair.
# Both run fp32 on the CPU but sum in other orders (oneDNN against MLAS kernels, Conv+BN fused by
# onnxruntime), which moves the costs by ~1e-7 relative, and the disparity, a softmax-weighted
# sum over up to maxdisp levels, by (disparity range) x that. Measured (bench/results/onnx.json,
# tests/test_export.py): the default network (width 8, 1 hourglass, maxdisp 128) trained for
# 150 steps differs by at most 2.4e-4 px at 128x416 and 4.8e-4 px at 384x1248 (random pairs;
# 1.5e-4 on rendered pairs). A wrong graph differs by 0.1 px and more (a dynamic export off
# its traced size: 0.7 to 9.5 px). 1e-2 px sits between the two, 20x above the noise (room for
# the larger paper network), and far below anything a metric here resolves (the disparity
# PNGs store 1/256 px). An untrained model can exceed it at single pixels: its costs are huge,
# the softmax nearly one-hot, and near-ties between distant levels flip (up to 39 px measured).
DEFAULT_TOLERANCE_PX = 1e-2


class OnnxExtraMissingError(UserError, ImportError):
    """onnx, onnxscript or onnxruntime is not installed."""


class ExportArgumentError(UserError, ValueError):
    """An export size, a sample image or the output path cannot be used."""


class ExportCheckError(UserError, RuntimeError):
    """onnxruntime's disparity differs from PyTorch's by more than the tolerance."""


class DynamicExportError(ExportCheckError):
    """A graph exported for any size gives wrong results at a size other than the traced one."""


def require_onnx_modules() -> None:
    """Raise OnnxExtraMissingError naming the missing modules and how to install them."""
    missing = []
    for name in ONNX_MODULES:
        try:
            importlib.import_module(name)
        except ImportError:
            missing.append(name)
    if missing:
        raise OnnxExtraMissingError(f"ONNX export needs {', '.join(missing)}, which is not "
                                    f"installed: {INSTALL_HINT}")


def round_up(value: int, multiple: int = STACKHOURGLASS_SIZE_MULTIPLE) -> int:
    return -(-value // multiple) * multiple


def check_export_size(height: int, width: int) -> None:
    """Raise ExportArgumentError unless H and W are positive multiples of 16 (the network's
    coarsest stride); the message names --height/--width and the sizes to use instead."""
    multiple = STACKHOURGLASS_SIZE_MULTIPLE
    for value, flag in ((height, "--height"), (width, "--width")):
        if value < 1 or value % multiple:
            suggestion = round_up(max(value, 1), multiple)
            raise ExportArgumentError(
                f"{flag} {value} is not a positive multiple of {multiple}: use {suggestion} "
                f"({multiple} is the network's coarsest stride), and pad the images to it (see "
                "`lrstereo export -h`)")


def prepare_pair(left_rgb: np.ndarray, right_rgb: np.ndarray, height: int,
                 width: int) -> tuple[torch.Tensor, torch.Tensor, int]:
    """The graph's inputs for an H x W x 3 uint8 RGB pair: normalised, zero-padded at the top
    and on the right to (1, 3, height, width). Returns left, right and the rows added at the
    top (the prediction of the image is disparity[0, top:, :image width])."""
    image_height, image_width = left_rgb.shape[:2]
    if left_rgb.shape != right_rgb.shape:
        raise ExportArgumentError(f"the left image is {image_width}x{image_height} but the right "
                                  f"one {right_rgb.shape[1]}x{right_rgb.shape[0]}: give a "
                                  "rectified pair of one size")
    if image_height > height or image_width > width:
        raise ExportArgumentError(
            f"the sample pair is {image_width}x{image_height}, larger than the export size "
            f"{width}x{height}: give --height {round_up(max(height, image_height))} "
            f"--width {round_up(max(width, image_width))}, or leave both out")
    top, right = height - image_height, width - image_width
    padded = []
    for rgb in (left_rgb, right_rgb):
        image = normalize_image(rgb).unsqueeze(0)
        # F.pad's order for the last two dims: (left, right, top, bottom), as pad_to_multiple.
        padded.append(torch.nn.functional.pad(image, (0, right, top, 0)))
    return padded[0], padded[1], top


def random_pair(height: int, width: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Two H x W x 3 uint8 images of uniform noise: a check input with the images' value range."""
    generator = np.random.default_rng(seed)
    return tuple(generator.integers(0, 256, size=(height, width, 3), dtype=np.uint8)
                 for _ in range(2))


def onnx_session(path, threads: int | None = None):
    """An onnxruntime CPU session of the file; `threads`: intra-op threads (None: its default)."""
    import onnxruntime

    options = onnxruntime.SessionOptions()
    # Fatal messages only: a failing run comes back as an exception, which the callers report;
    # onnxruntime would print the same failure to stderr once more.
    options.log_severity_level = 4
    if threads is not None:
        options.intra_op_num_threads = threads
    return onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def onnx_disparity(session, left: torch.Tensor, right: torch.Tensor) -> np.ndarray:
    """The graph's disparity (1, H, W) for prepared inputs (1, 3, H, W)."""
    feeds = {INPUT_NAMES[0]: left.numpy(), INPUT_NAMES[1]: right.numpy()}
    return session.run([OUTPUT_NAME], feeds)[0]


def torch_disparity(model: torch.nn.Module, left: torch.Tensor, right: torch.Tensor) -> np.ndarray:
    with torch.no_grad():
        return model(left, right).numpy()


def max_abs_difference(model: torch.nn.Module, session, left: torch.Tensor,
                       right: torch.Tensor) -> float:
    """max |onnxruntime - PyTorch| of the disparity (px) for one prepared pair, both on the CPU."""
    expected = torch_disparity(model, left, right)
    actual = onnx_disparity(session, left, right)
    return float(np.abs(actual.astype(np.float64) - expected).max())


def _export_to_file(model: torch.nn.Module, path: Path, height: int, width: int,
                    dynamic: bool) -> None:
    example = tuple(torch.zeros(1, 3, height, width) for _ in INPUT_NAMES)
    dynamic_shapes = None
    if dynamic:
        # Sizes in steps of 16, as the network takes them; batch stays 1.
        rows = torch.export.Dim("height_16", min=1)
        columns = torch.export.Dim("width_16", min=1)
        size = {2: STACKHOURGLASS_SIZE_MULTIPLE * rows, 3: STACKHOURGLASS_SIZE_MULTIPLE * columns}
        dynamic_shapes = (size, size)
    with warnings.catch_warnings():
        # left and right share their dims; torch says so once per dim, which is no news here.
        warnings.filterwarnings("ignore", message=".*The axis name.*will not be used")
        program = torch.onnx.export(model, example, dynamo=True, verbose=False,
                                    input_names=list(INPUT_NAMES), output_names=[OUTPUT_NAME],
                                    opset_version=ONNX_OPSET, dynamic_shapes=dynamic_shapes,
                                    external_data=False)
    # One file with the weights inside: a PSMNet is ~21 MB at most, far below protobuf's 2 GB.
    program.save(str(path), external_data=False)


def export_onnx(model: torch.nn.Module, path, height: int, width: int,
                check_pair: tuple[np.ndarray, np.ndarray] | None = None, dynamic: bool = False,
                tolerance: float = DEFAULT_TOLERANCE_PX) -> dict:
    """Export `model` (eval mode, CPU) to `path` for inputs of height x width; check it.

    The check runs onnxruntime and PyTorch on the CPU on `check_pair` (H x W x 3 uint8 RGB,
    at most the export size, padded to it; default: a random pair of the export size) and, for
    a dynamic graph, on the pair padded to (height + 16, width + 32) as well. The file is
    written only when every check is within `tolerance` px (ExportCheckError, for a dynamic
    graph DynamicExportError, otherwise). Returns {"path", "height", "width", "dynamic",
    "opset", "checks": [{"height", "width", "max_abs_diff_px"}], "tolerance_px"}.
    """
    require_onnx_modules()
    check_export_size(height, width)
    path = Path(path)
    if path.is_dir():
        raise ExportArgumentError(f"--onnx {path} is a folder: give a file name, e.g. "
                                  f"{path / 'model.onnx'}")
    left_rgb, right_rgb = check_pair if check_pair is not None else random_pair(height, width)
    check_sizes = [(height, width)]
    if dynamic:
        check_sizes.append((height + STACKHOURGLASS_SIZE_MULTIPLE,
                            width + 2 * STACKHOURGLASS_SIZE_MULTIPLE))
    check_inputs = [prepare_pair(left_rgb, right_rgb, *size)[:2] for size in check_sizes]

    model = model.cpu().eval()
    checks = []

    def export_and_check(temporary: Path) -> None:
        # through the one writer: renamed into place only once checked, so no unchecked file is
        # left, and a full or read-only disk is one OutputFileError line
        _export_to_file(model, temporary, height, width, dynamic)
        session = onnx_session(temporary)
        for (check_height, check_width), (left, right) in zip(check_sizes, check_inputs):
            difference = _checked_difference(model, session, left, right, dynamic, tolerance,
                                             path)
            checks.append({"height": check_height, "width": check_width,
                           "max_abs_diff_px": difference})

    write_file(path, export_and_check)
    return {"path": str(path), "height": height, "width": width, "dynamic": dynamic,
            "opset": ONNX_OPSET, "checks": checks, "tolerance_px": tolerance}


def _checked_difference(model, session, left, right, dynamic: bool, tolerance: float,
                        path: Path) -> float:
    """max |onnxruntime - PyTorch| (px) of one prepared pair; raises ExportCheckError
    (DynamicExportError for a dynamic graph) when it exceeds `tolerance` or onnxruntime cannot
    run the graph at this size."""
    height, width = left.shape[-2:]
    if dynamic:
        error_type = DynamicExportError
        advice = ("A dynamic graph is right only at its traced size: PSMNet's cost volume "
                  "(unfold with the feature width as window) and its SPP pooling (window "
                  "clamped to the feature size) export with their traced sizes as constants "
                  "(see pipeline/onnx_export.py). Export a fixed size instead: leave out "
                  "--dynamic and give --height/--width.")
    else:
        error_type = ExportCheckError
        advice = ("A model with untrained (random) weights can differ this much at single "
                  "pixels; a trained one should not (see --tolerance).")

    def failure(problem: str) -> ExportCheckError:
        return error_type(f"{problem}; {path} was not written. {advice}")

    expected = torch_disparity(model, left, right)
    try:
        actual = onnx_disparity(session, left, right)
    except Exception as error:  # noqa: BLE001 - onnxruntime's failures derive from Exception only
        lines = str(error).strip().splitlines()
        raise failure(f"onnxruntime could not run the graph at {width}x{height}: "
                      f"{lines[0] if lines else type(error).__name__}") from None
    if actual.shape != expected.shape:
        raise failure(f"at {width}x{height} the graph returned a disparity of shape "
                      f"{actual.shape}, PyTorch {expected.shape}")
    difference = float(np.abs(actual.astype(np.float64) - expected).max())
    if not difference <= tolerance:  # `not <=` also catches NaN
        raise failure(f"at {width}x{height} onnxruntime's disparity differs from PyTorch's by up "
                      f"to {difference:.3g} px, more than the tolerance {tolerance:g} px")
    return difference
