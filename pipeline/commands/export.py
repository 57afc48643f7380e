"""`lrstereo export`: a trained model as an ONNX graph, checked against PyTorch with onnxruntime.

    lrstereo export --checkpoint models/finetune/model.pt --onnx model.onnx
                    [--height H --width W] [--left L.png --right R.png] [--dynamic]
                    [--tolerance 0.01]
    lrstereo export --checkpoint pretrained_sceneflow.tar --maxdisp 192 --align-corners ...

The checkpoint is a model.pt written by training (its settings inside) or, as in `lrstereo
predict`, one without them such as the original PSMNet's .tar, given its model settings as
flags (--maxdisp, --align-corners/--no-align-corners, --model-width, ...).

The graph (pipeline.onnx_export: torch.onnx.export with dynamo=True, as the TorchScript exporter
fails on the cost volume's `unfold`; opset 20; the weights inside the one file):

    inputs  "left", "right"  float32 (1, 3, H, W): RGB / 255, then per channel (x - mean) / std
                             with the ImageNet mean (0.485, 0.456, 0.406) and std (0.229, 0.224,
                             0.225), as pipeline.models.inference.normalize_image
    output  "disparity"      float32 (1, H, W): disparity of the left image in px

H x W is the export size: --height/--width, multiples of 16 (the network's coarsest stride);
default the --left image's size rounded up to 16, or 384x1248 (KITTI's 375x1242 rounded up)
without one. Normalisation and padding are NOT in the graph: normalise each image, then pad
with zeros at the top and on the right to H x W (as `lrstereo predict` pads to a multiple of
16; `prepare_pair` in pipeline.onnx_export does both), and cut the output back to
disparity[0, top:, :image width] (top = H - image height).

Before the file is written, onnxruntime (CPU) and PyTorch (CPU) predict one pair, --left/
--right padded to H x W or a random pair of that size, and the largest difference of their
disparities is printed; above --tolerance px nothing is written and the command exits 1.

--dynamic asks for a graph of any H and W (multiples of 16). It is checked at H x W and at
(H + 16) x (W + 32), and with the current network it fails the second check and is not
written: the cost volume and the SPP pooling export with their traced sizes as constants (see
pipeline/onnx_export.py). Export one fixed size per image size instead.

Needs the optional `onnx` extra (onnx, onnxscript, onnxruntime): pip install -e '.[onnx]'.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pipeline.commands._model_settings import add_model_setting_arguments, given_model_settings
from pipeline.engine.model_loading import load_model
from pipeline.errors import UserError
from pipeline.io import read_image
from pipeline.onnx_export import (
    DEFAULT_TOLERANCE_PX,
    check_export_size,
    export_onnx,
    require_onnx_modules,
    round_up,
)

# KITTI 2015's 375 x 1242 images, rounded up to the multiple of 16 the network takes.
DEFAULT_EXPORT_SIZE = (384, 1248)


# Shown by `lrstereo export -h`: what a user of the file needs to feed it.
GRAPH_HELP = """\
the graph:
  inputs  left, right  float32 1x3xHxW: RGB / 255, then (x - mean) / std per channel,
                       ImageNet mean (0.485, 0.456, 0.406), std (0.229, 0.224, 0.225)
  output  disparity    float32 1xHxW, px
  An image smaller than HxW: normalise it, pad zeros at the top and on the right to HxW, and
  cut the output back to disparity[0, H - image height:, :image width].
"""


class ExportFlagError(UserError, ValueError):
    """A combination of `lrstereo export` flags that cannot be used."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = GRAPH_HELP
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("--checkpoint", required=True, type=Path,
                        help="model.pt written by training (holds the model settings), or a "
                             "checkpoint without them such as the original PSMNet's .tar, "
                             "with the model settings below")
    parser.add_argument("--onnx", required=True, type=Path, help="the ONNX file to write")
    parser.add_argument("--height", type=int, default=None,
                        help="input height of the graph, a multiple of 16 (default: the --left "
                             f"image's, rounded up to 16, else {DEFAULT_EXPORT_SIZE[0]})")
    parser.add_argument("--width", type=int, default=None,
                        help="input width of the graph, a multiple of 16 (default: the --left "
                             f"image's, rounded up to 16, else {DEFAULT_EXPORT_SIZE[1]})")
    parser.add_argument("--left", type=Path, default=None,
                        help="left image of a pair to check the export on (default: random)")
    parser.add_argument("--right", type=Path, default=None, help="right image of that pair")
    parser.add_argument("--dynamic", action="store_true",
                        help="try a graph of any height and width; with this network it fails "
                             "its check at a second size and is not written (why: "
                             "pipeline/onnx_export.py)")
    parser.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE_PX,
                        help="largest |ONNX - PyTorch| disparity (px) on the check pair that "
                             f"still writes the file (default {DEFAULT_TOLERANCE_PX:g})")
    add_model_setting_arguments(parser)


def run(args: argparse.Namespace) -> int:
    if (args.left is None) != (args.right is None):
        raise ExportFlagError("give --left and --right together (the check pair), or neither")
    if (args.height is None) != (args.width is None):
        raise ExportFlagError("give --height and --width together, or neither")
    if not args.tolerance >= 0:
        raise ExportFlagError(f"--tolerance must be a number >= 0 (px), got {args.tolerance}")
    require_onnx_modules()  # before the model is loaded: a missing extra is the first thing said

    check_pair = None
    if args.left is not None:
        check_pair = (read_image(args.left), read_image(args.right))
    if args.height is not None:
        height, width = args.height, args.width
    elif check_pair is not None:
        image_height, image_width = check_pair[0].shape[:2]
        height, width = round_up(image_height), round_up(image_width)
    else:
        height, width = DEFAULT_EXPORT_SIZE
    check_export_size(height, width)

    model, _ = load_model(args.checkpoint, "cpu", given_model_settings(args))
    report = export_onnx(model, args.onnx, height, width, check_pair=check_pair,
                         dynamic=args.dynamic, tolerance=args.tolerance)
    sample = f"{args.left} / {args.right}" if check_pair is not None else "a random pair"
    for check in report["checks"]:
        print(f"checked on {sample} at {check['width']}x{check['height']}: max |onnxruntime - "
              f"PyTorch| = {check['max_abs_diff_px']:.3g} px (tolerance {args.tolerance:g})")
    kind = "any height x width" if args.dynamic else f"1x3x{height}x{width}"
    print(f"wrote {report['path']} (inputs left, right: float32 {kind}, ImageNet-normalised; "
          "output disparity in px)")
    return 0
