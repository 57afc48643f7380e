"""`lrstereo evaluate`: score a folder of predicted disparity PNGs against KITTI ground truth.

    lrstereo evaluate --pred PRED_DIR --gt KITTI_TRAINING_DIR [--split LIST] [--noc]
                      [--bins 0,10,...,80] --out metrics.json

PRED_DIR holds <image_id>.png in KITTI's format (uint16, disparity * 256), one per image of the
ground-truth set (every *_10 frame of KITTI_TRAINING_DIR, or the ids of the split list).
A PNG value of 0 (no prediction) is scored as disparity 0, not interpolated as KITTI's devkit
does; how many scored pixels had one is reported (see pipeline.prediction_scoring).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pipeline.datasets import make_reader
from pipeline.errors import UserError
from pipeline.metrics import DEFAULT_DEPTH_EDGES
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
                        help="KITTI 2015 training/ folder (the one holding image_2/)")
    parser.add_argument("--split", type=Path, default=None,
                        help="split list file (one image id per line); default: every image")
    parser.add_argument("--noc", action="store_true",
                        help="score non-occluded pixels only (disp_noc_0), "
                             "not all pixels (disp_occ_0)")
    default_bins = ",".join(f"{edge:g}" for edge in DEFAULT_DEPTH_EDGES)
    parser.add_argument("--bins", type=_depth_edges, default=DEFAULT_DEPTH_EDGES,
                        help=f"depth bin edges in metres (default {default_bins})")
    parser.add_argument("--out", required=True, type=Path, help="metrics JSON file to write")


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
    try:
        options = {"occluded": not args.noc}
        if args.split is not None:
            options["split_file"] = args.split
        reader = make_reader("kitti2015", args.gt, **options)
        metrics = evaluate_prediction_folder(args.pred, reader, args.bins)
    except (UserError, ValueError) as error:
        print(f"lrstereo evaluate: error: {error}", file=sys.stderr)
        return 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(metrics, indent=2) + "\n")
    print_summary(metrics)
    print(f"wrote {args.out}")
    return 0
