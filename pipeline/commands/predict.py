"""`lrstereo predict`: disparity (and depth, point cloud) of one rectified stereo pair or many.

One pair, as before:

    lrstereo predict --checkpoint models/finetune/model.pt --left L.png --right R.png --out DIR
                     [--focal F --baseline B [--cx CX --cy CY] [--max-depth 80]] [--device auto]
                     [--precision auto]

writes DIR/disparity.png (KITTI uint16, disparity * 256) and DIR/disparity_color.png; with
--focal (px) and --baseline (m) also DIR/depth.npy (float32 metres), DIR/depth.png (uint16,
metres * 256, KITTI's depth format), DIR/depth_color.png and DIR/points.ply (coloured point
cloud, binary PLY). Every argument is checked before the model runs, and the outputs are
written all or none (pipeline.engine.stereo_prediction): a failure leaves no new file in DIR.

Many pairs, one of three ways:

    lrstereo predict ... --left-dir LEFT --right-dir RIGHT   pairs matched by file name
    lrstereo predict ... --left 'a/*.png' --right 'b/*.png'  matched in sorted path order
    lrstereo predict ... --kitti-root training/             image_2/ + image_3/, the _10 frames
                     [--format kitti middlebury depth color ply] [--method-name LRPSMNet]

write, for each pair, the --format outputs under DIR (default kitti: DIR/disp_0/<name>.png, the
KITTI 2015 submission layout; middlebury: DIR/middlebury/<name>/disp0<METHOD>.pfm and
time<METHOD>.txt; the file list is in pipeline.engine.stereo_prediction). <name> is the KITTI image id,
else the left file's stem (the left file's folder name when stems repeat, as with Middlebury's
<scene>/im0.png). depth and ply need --focal/--baseline, or a KITTI root's calib_cam_to_cam/.
A pair whose outputs all exist is skipped (--overwrite predicts it again), so an interrupted run
goes on where it stopped. Pairs may differ in size. The end prints the seconds per pair.

The checkpoint is a model.pt written by training, which records the model's settings (a
settings flag given with it must agree), or one without them, such as the original PSMNet
release's .tar, with the settings as flags:

    lrstereo predict --checkpoint pretrained_sceneflow.tar --maxdisp 192 --align-corners ...
                     [--model-width 32] [--num-hourglasses 3] [--variant stackhourglass]
                     [--no-negate-cost]

--maxdisp and --align-corners/--no-align-corners are needed there; the others default to the
original's. The work is pipeline.engine.stereo_prediction's StereoModel and StereoPrediction,
the objects the Python API (pipeline.stereo) gives.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

from pipeline.commands._model_settings import add_model_setting_arguments, given_model_settings
from pipeline.engine.prediction_inputs import (
    PairCalibration,
    is_single_pair,
    pairs_from_folders,
    pairs_from_kitti_root,
    pairs_from_patterns,
)
from pipeline.engine.prediction_outputs import (
    DEFAULT_METHOD_NAME,
    DEFAULT_OUTPUT_FORMATS,
    DEFAULT_POINT_CLOUD_MAX_DEPTH,
    OUTPUT_FORMATS,
)
from pipeline.engine.stereo_prediction import (
    BatchResult,
    predict_files,
    predict_pairs,
)
from pipeline.errors import UserError
from pipeline.runtime import DEVICE_CHOICES, PRECISION_CHOICES

PROG = "lrstereo predict"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, type=Path,
                        help="model.pt written by training (holds the model settings), or a "
                             "checkpoint without them such as the original PSMNet's .tar, "
                             "with the model settings below")
    inputs = parser.add_argument_group(
        "input, one of", "--left/--right (one pair, or files and globs), "
                         "--left-dir/--right-dir, --kitti-root")
    inputs.add_argument("--left", nargs="+", metavar="FILE_OR_GLOB",
                        help="left image of the pair; or several files, or a quoted glob such "
                             "as 'left/*.png' (matched with --right in sorted order)")
    inputs.add_argument("--right", nargs="+", metavar="FILE_OR_GLOB",
                        help="right image of the pair (or files, or a glob, as --left)")
    inputs.add_argument("--left-dir", type=Path, metavar="DIR", help="folder of left images")
    inputs.add_argument("--right-dir", type=Path, metavar="DIR",
                        help="folder of right images, with the file names of --left-dir")
    inputs.add_argument("--kitti-root", type=Path, metavar="DIR",
                        help="KITTI 2015 training/ or testing/ folder: image_2/, image_3/ "
                             "(the _10 frames), calib_cam_to_cam/ if there")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument("--format", nargs="+", choices=OUTPUT_FORMATS, default=None,
                        metavar="FORMAT",
                        help=f"outputs of many pairs, one or more of {', '.join(OUTPUT_FORMATS)} "
                             "(default: "
                             f"{' '.join(DEFAULT_OUTPUT_FORMATS)}); given with one --left/--right "
                             "pair, it writes that pair in these formats")
    parser.add_argument("--method-name", default=DEFAULT_METHOD_NAME, metavar="NAME",
                        help="XXX of the middlebury format's disp0XXX.pfm and timeXXX.txt "
                             f"(default {DEFAULT_METHOD_NAME})")
    parser.add_argument("--overwrite", action="store_true",
                        help="predict pairs whose outputs exist again (default: skip them)")
    parser.add_argument("--focal", type=float, default=None,
                        help="focal length in px (with --baseline: depth and point cloud)")
    parser.add_argument("--baseline", type=float, default=None, help="stereo baseline in metres")
    parser.add_argument("--cx", type=float, default=None,
                        help="principal point x in px (default: the image centre)")
    parser.add_argument("--cy", type=float, default=None,
                        help="principal point y in px (default: the image centre)")
    parser.add_argument("--max-depth", type=float, default=DEFAULT_POINT_CLOUD_MAX_DEPTH,
                        help="farthest point (m) of the point cloud and the depth colour scale "
                             f"(default {DEFAULT_POINT_CLOUD_MAX_DEPTH:g})")
    parser.add_argument("--device", choices=DEVICE_CHOICES, default="auto",
                        help="auto: the GPU when there is one (default)")
    parser.add_argument("--precision", choices=PRECISION_CHOICES, default="auto",
                        help="auto (default: fp16 on CUDA, bf16 on a CPU with bf16 in "
                             "hardware, else fp32), fp32, bf16 or fp16 (CUDA only)")
    add_model_setting_arguments(parser)


def _usage_error(message: str) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return 2


def _input_problem(args: argparse.Namespace) -> str | None:
    """Why the input flags do not name one way of giving pairs, or None when they do."""
    forms = {"--left/--right": (args.left, args.right),
             "--left-dir/--right-dir": (args.left_dir, args.right_dir),
             "--kitti-root": (args.kitti_root,)}
    given = [name for name, values in forms.items() if any(v is not None for v in values)]
    if len(given) != 1:
        return ("give the pairs one way: --left/--right, --left-dir/--right-dir or --kitti-root"
                + (f", not {' and '.join(given)}" if given else ""))
    values = forms[given[0]]
    if any(value is None for value in values):
        return f"give {given[0]} together"
    return None


def _print_summary(result: BatchResult, out_dir: Path) -> None:
    total = len(result.predicted) + len(result.skipped)
    if not result.predicted:
        print(f"all {total} pairs had their outputs in {out_dir} already: nothing predicted "
              "(--overwrite predicts them again)")
        return
    print(f"predicted {len(result.predicted)} of {total} pairs into {out_dir}"
          + (f" ({len(result.skipped)} skipped: their outputs were there)"
             if result.skipped else ""))
    print(f"seconds per pair: median {statistics.median(result.seconds):.3f}, "
          f"mean {statistics.fmean(result.seconds):.3f} (the model alone: median "
          f"{statistics.median(result.model_seconds):.3f}, "
          f"mean {statistics.fmean(result.model_seconds):.3f}; skipped pairs not counted)")


def run(args: argparse.Namespace) -> int:
    if (args.focal is None) != (args.baseline is None):
        return _usage_error("give --focal and --baseline together (depth needs both)")
    problem = _input_problem(args)
    if problem is not None:
        return _usage_error(problem)
    settings = given_model_settings(args)
    try:
        if args.left is not None and args.format is None and is_single_pair(args.left, args.right):
            paths = predict_files(args.checkpoint, args.left[0], args.right[0], args.out,
                                  focal=args.focal, baseline=args.baseline, cx=args.cx,
                                  cy=args.cy, device=args.device, max_depth=args.max_depth,
                                  precision=args.precision, settings=settings)
            for name, path in paths.items():
                print(f"wrote {name}: {path}")
            return 0
        if args.kitti_root is not None:
            pairs = pairs_from_kitti_root(args.kitti_root)
        elif args.left_dir is not None:
            pairs = pairs_from_folders(args.left_dir, args.right_dir)
        else:
            pairs = pairs_from_patterns(args.left, args.right)
        calibration = None
        if args.focal is not None:
            calibration = PairCalibration(args.focal, args.baseline, args.cx, args.cy)
        result = predict_pairs(args.checkpoint, pairs, args.out,
                               formats=args.format or DEFAULT_OUTPUT_FORMATS,
                               calibration=calibration, device=args.device,
                               max_depth=args.max_depth, method_name=args.method_name,
                               overwrite=args.overwrite, precision=args.precision,
                               settings=settings)
    except (UserError, ValueError, RuntimeError) as error:  # RuntimeError: --device cuda, no GPU
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 1
    _print_summary(result, args.out)
    return 0
