"""`lrstereo evaluate`: score a folder of predicted disparity PNGs against a dataset's ground truth.

    lrstereo evaluate --pred PRED_DIR --gt DATASET_ROOT [--kind kitti2015] [--split LIST]
                      [--noc] [--masks masks.h5] [--bins 0,10,...,80] --out metrics.json

PRED_DIR holds <image_id>.png in KITTI's format (uint16, disparity * 256), one per image of the
ground-truth set (every image of DATASET_ROOT in the --kind layout, e.g. every *_10 frame of a
KITTI training folder, or the ids of the split list).
A PNG value of 0 (no prediction) is scored as disparity 0, not interpolated as KITTI's devkit
does; how many scored pixels had one is reported (see pipeline.prediction_scoring).

The fg/bg split uses the dataset's own vehicle annotation (KITTI 2015's obj_map, a rig folder's
foreground/) where it has one, else the masks of --masks (a cache of `lrstereo masks` or the
masks stage), else none (fg/bg figures n/a); the command prints which.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import sys
from pathlib import Path

from pipeline.datasets import READERS, make_reader
from pipeline.errors import UserError
from pipeline.masks.store import foreground_masks
from pipeline.metrics import DEFAULT_DEPTH_EDGES
from pipeline.output_files import check_output_file, messages_stream, write_json
from pipeline.prediction_scoring import INVALID_PREDICTION_POLICY, evaluate_prediction_folder


def _depth_edges(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(value) for value in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"'{text}' is not a comma-separated list of depths in metres, e.g. 0,10,20"
        ) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--pred", required=True, type=Path,
                        help="folder of predicted disparity PNGs, <image_id>.png")
    parser.add_argument("--gt", required=True, type=Path,
                        help="ground-truth dataset root: for KITTI the training/ folder "
                             "(holding image_2/), for a rig folder the one holding "
                             "calibration.json")
    parser.add_argument("--kind", default="kitti2015", choices=sorted(READERS),
                        help="dataset layout of --gt (default kitti2015)")
    parser.add_argument("--split", type=Path, default=None,
                        help="split list file (one image id per line); default: every image")
    parser.add_argument("--noc", action="store_true",
                        help="score non-occluded pixels only (KITTI: disp_noc_0), "
                             "not all pixels (disp_occ_0)")
    add_masks_argument(parser)
    default_bins = ",".join(f"{edge:g}" for edge in DEFAULT_DEPTH_EDGES)
    parser.add_argument("--bins", type=_depth_edges, default=DEFAULT_DEPTH_EDGES,
                        help=f"depth bin edges in metres (default {default_bins})")
    parser.add_argument("--out", required=True, type=Path, help="metrics JSON file to write")


def add_masks_argument(parser: argparse.ArgumentParser) -> None:
    """--masks, shared with `lrstereo stats`."""
    parser.add_argument("--masks", type=Path, default=None,
                        help="mask cache (HDF5 of `lrstereo masks` or the masks stage) whose "
                             "vehicle masks split fg/bg where the dataset has no annotation of "
                             "its own (no obj_map)")


def reader_options(args: argparse.Namespace) -> dict:
    """The reader options of --split and --noc; --noc only for layouts that have noc maps."""
    options = {}
    if args.split is not None:
        options["split_file"] = args.split
    if args.noc:
        if "occluded" not in inspect.signature(READERS[args.kind]).parameters:
            raise UserError(f"--noc: the {args.kind} layout has no non-occluded disparity maps; "
                            "leave --noc out")
        options["occluded"] = False
    return options


def _format(value, unit: str = "") -> str:
    return "n/a" if value is None else f"{value:.3f}{unit}"


def print_summary(metrics: dict) -> None:
    """A few lines: D1 and EPE for all/fg/bg, depth EPE per bin."""
    print(f"{metrics['images']} images, {metrics['pixels']['all']} pixels "
          f"({metrics['pixels']['fg']} foreground, {metrics['pixels']['bg']} background)")
    for name, unit in (("d1", " %"), ("epe", " px")):
        values = metrics[name]
        print(f"{name.upper():>4}: all {_format(values['all'], unit)}  "
              f"fg {_format(values['fg'], unit)}  bg {_format(values['bg'], unit)}")
    bins = "  ".join(f"{name}: {_format(value)}" for name, value in metrics["depth_epe"].items())
    print(f"depth EPE (m) by true depth: {bins}")
    invalid = metrics["invalid_predictions"]
    share = None if invalid["share"] is None else 100.0 * invalid["share"]
    print(f"invalid predictions (PNG value 0): {invalid['pixels']} of {metrics['pixels']['all']} "
          f"scored pixels ({_format(share, ' %')}); {INVALID_PREDICTION_POLICY}")


def run(args: argparse.Namespace) -> int:
    check_output_file(args.out)  # before the scoring: a folder named --out is said at once
    try:
        reader = make_reader(args.kind, args.gt, **reader_options(args))
        masks, foreground_line = foreground_masks(args.masks, reader)
        metrics = evaluate_prediction_folder(args.pred, reader, args.bins, masks=masks)
    except (UserError, ValueError) as error:
        print(f"lrstereo evaluate: error: {error}", file=sys.stderr)
        return 1
    write_json(args.out, metrics)
    with contextlib.redirect_stdout(messages_stream(args.out)):  # stdout may be the file
        print_summary(metrics)
        print(foreground_line)
        print(f"wrote {args.out}")
    return 0
