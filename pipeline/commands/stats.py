"""`lrstereo stats`: pixel statistics of a dataset, fg/bg x near/far shares (paper Table 1).

    lrstereo stats --root DATASET_ROOT [--kind kitti2015] [--split LIST] [--masks masks.h5]
                   [--near-far-depth 20] --out stats.json

Foreground is the dataset's own vehicle annotation (KITTI 2015's obj_map, a rig folder's
foreground/) where it has one, else the masks of --masks; the command prints which.
"""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

from pipeline.commands.evaluate import add_masks_argument
from pipeline.datasets import READERS, make_reader
from pipeline.masks.store import foreground_masks
from pipeline.output_files import check_output_file, messages_stream, write_json
from pipeline.pixel_statistics import GROUPS, pixel_statistics


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--root", required=True, type=Path,
                        help="dataset root (for KITTI the training/ folder holding image_2/)")
    parser.add_argument("--kind", default="kitti2015", choices=sorted(READERS),
                        help="dataset layout (default kitti2015); fg/bg needs its own "
                             "annotation (obj_map/) or --masks")
    parser.add_argument("--split", type=Path, default=None,
                        help="split list file (one image id per line); default: every image")
    add_masks_argument(parser)
    parser.add_argument("--near-far-depth", type=float, default=20.0,
                        help="depth in metres separating near from far (default 20)")
    parser.add_argument("--out", required=True, type=Path, help="statistics JSON file to write")


def run(args: argparse.Namespace) -> int:
    check_output_file(args.out)  # before the counting: a folder named --out is said at once
    options = {"split_file": args.split} if args.split is not None else {}
    reader = make_reader(args.kind, args.root, **options)
    masks, foreground_line = foreground_masks(args.masks, reader)
    stats = pixel_statistics(reader, near_far_depth=args.near_far_depth, progress=True,
                             masks=masks)
    write_json(args.out, stats)
    with contextlib.redirect_stdout(messages_stream(args.out)):  # stdout may be the file
        print(f"{stats['images']} images, {stats['valid_pixels']} valid pixels "
              f"(near/far at {stats['near_far_depth']:g} m)")
        for group in GROUPS:
            print(f"  {group:8s} {stats['percent'][group]:6.2f} %  ({stats['counts'][group]} px)")
        print(foreground_line)
    return 0
