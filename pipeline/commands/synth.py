"""`lrstereo synth`: render the embedded synthetic driving-stereo benchmark (KITTI 2015 layout).

    lrstereo synth --out DIR --num N --seed S [--height H --width W --focal F --baseline B
                   --camera-height M --sparse --sparse-density D --workers K] [--replace]

DIR receives image_2/, image_3/, disp_occ_0/, disp_noc_0/, obj_map/, calib_cam_to_cam/ and
annotations/, and reads back with `make_reader("kitti2015", DIR)`. A DIR that is not empty is
refused unless --replace is given; then the dataset in it is replaced whole, and only once the
new one is completely rendered (see pipeline.datasets.synthetic.render_dataset).

Every value is checked before anything is rendered or any folder touched (SynthConfig does it,
for the synth stage's params too): a bad one exits 1 with one line naming its flag.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pipeline.datasets.synthetic import SynthConfig, SynthConfigError, render_dataset
from pipeline.errors import UserError

_DEFAULTS = SynthConfig()

# The flag of each SynthConfig field this command sets, for its error messages.
FLAGS = {"num_images": "--num", "seed": "--seed", "height": "--height", "width": "--width",
         "focal": "--focal", "baseline": "--baseline", "camera_height": "--camera-height",
         "sparse_density": "--sparse-density"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, type=Path, help="folder to write the benchmark into")
    parser.add_argument("--num", type=int, default=_DEFAULTS.num_images,
                        help=f"number of stereo pairs (default {_DEFAULTS.num_images})")
    parser.add_argument("--seed", type=int, default=_DEFAULTS.seed,
                        help=f"random seed; pair i depends on (seed, i) only (default {_DEFAULTS.seed})")
    parser.add_argument("--height", type=int, default=_DEFAULTS.height, help="image height in px")
    parser.add_argument("--width", type=int, default=_DEFAULTS.width, help="image width in px")
    parser.add_argument("--focal", type=float, default=_DEFAULTS.focal, help="focal length in px")
    parser.add_argument("--baseline", type=float, default=_DEFAULTS.baseline, help="baseline in m")
    parser.add_argument("--camera-height", type=float, default=_DEFAULTS.camera_height,
                        help="camera height above the road in m")
    parser.add_argument("--sparse", action="store_true",
                        help="ground truth on LiDAR-like scan lines only (default: dense)")
    parser.add_argument("--sparse-density", type=float, default=_DEFAULTS.sparse_density,
                        help="share of image rows with a scan line when --sparse")
    parser.add_argument("--workers", type=int, default=1,
                        help="render in this many processes (same files for any number)")
    parser.add_argument("--replace", action="store_true",
                        help="replace the dataset already in --out (default: refuse a folder "
                             "that is not empty)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


class SynthFlagError(UserError, ValueError):
    """A flag of `lrstereo synth` that no dataset can be rendered with."""


def config_of(args: argparse.Namespace) -> SynthConfig:
    """The SynthConfig of the flags; a value it refuses is an error naming the flag."""
    try:
        return SynthConfig(
            num_images=args.num, seed=args.seed, height=args.height, width=args.width,
            focal=args.focal, baseline=args.baseline, camera_height=args.camera_height,
            sparse=args.sparse, sparse_density=args.sparse_density,
        )
    except SynthConfigError as error:
        raise SynthFlagError(f"{FLAGS.get(error.field, error.field)} {error.problem}") from None


def run(args: argparse.Namespace) -> int:
    config = config_of(args)
    if args.workers < 1:
        raise SynthFlagError(f"--workers must be a whole number >= 1 (render processes), got "
                             f"{args.workers}")
    try:
        ids = render_dataset(args.out, config, progress=not args.quiet, workers=args.workers,
                             replace=args.replace)
    except (UserError, ValueError) as error:  # a non-empty --out, or a bad setting
        print(f"lrstereo synth: error: {error}", file=sys.stderr)
        return 1
    print(f"wrote {len(ids)} stereo pairs to {args.out} (f * B = {config.focal * config.baseline:g} px*m)")
    return 0
