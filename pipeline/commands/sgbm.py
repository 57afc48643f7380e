"""`lrstereo sgbm`: OpenCV StereoSGBM disparities of a KITTI-layout set, for `lrstereo evaluate`.

    lrstereo sgbm --root KITTI_TRAINING_DIR [--split LIST] --out PRED_DIR
                  [--maxdisp 128] [--block-size 5]

Writes PRED_DIR/<image_id>.png (KITTI uint16, disparity * 256), dense: SGBM's holes are filled
as the KITTI devkit fills sparse results (see pipeline.baselines.opencv_sgbm), and prints the share of
pixels SGBM matched itself. Then: `lrstereo evaluate --pred PRED_DIR --gt KITTI_TRAINING_DIR`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pipeline.baselines.opencv_sgbm import SGBMConfig, sgbm_disparity
from pipeline.datasets import make_reader
from pipeline.io import DataFormatError, write_disparity_png
from pipeline.output_files import check_output_file


def add_arguments(parser: argparse.ArgumentParser) -> None:
    defaults = SGBMConfig()
    parser.add_argument("--root", required=True, type=Path,
                        help="KITTI 2015 training/ folder (the one holding image_2/)")
    parser.add_argument("--split", type=Path, default=None,
                        help="split list file (one image id per line); default: every image")
    parser.add_argument("--out", required=True, type=Path, help="folder to write <id>.png into")
    parser.add_argument("--maxdisp", type=int, default=defaults.maxdisp,
                        help=f"disparity search range in px (default {defaults.maxdisp})")
    parser.add_argument("--block-size", type=int, default=defaults.block_size,
                        help=f"matching block size, odd (default {defaults.block_size})")


def run(args: argparse.Namespace) -> int:
    try:
        config = SGBMConfig(maxdisp=args.maxdisp, block_size=args.block_size)
        reader = make_reader("kitti2015", args.root, split_file=args.split)
    except (DataFormatError, ValueError) as error:
        print(f"lrstereo sgbm: error: {error}", file=sys.stderr)
        return 1
    # before any matching: an --out that is a file, or below one, is said at once
    check_output_file(args.out / f"{reader.ids[0]}.png")
    matched = total = 0
    for image_id in tqdm(reader.ids, desc="sgbm", unit="pair"):
        sample = reader.load(image_id)
        disparity, valid = sgbm_disparity(sample.left, sample.right, config)
        write_disparity_png(args.out / f"{image_id}.png", disparity)
        matched, total = matched + int(np.count_nonzero(valid)), total + valid.size
    print(f"SGBM matched {100.0 * matched / max(total, 1):.1f} % of pixels itself; the rest filled")
    print(f"wrote {len(reader)} disparity maps to {args.out}")
    return 0
