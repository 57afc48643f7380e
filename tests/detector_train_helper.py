"""A tiny detector training in its own process, for the resume-after-kill test.

    python tests/detector_train_helper.py ROOT IDS OUT_PATH CHECKPOINT_PATH [--steps N]
                                          [--checkpoint-every K]

IDS is a comma-separated list of image ids under ROOT (a synthetic benchmark); the model is
saved to OUT_PATH, the training checkpoints go to CHECKPOINT_PATH (pipeline.masks.
detector_training). The recipe is TINY_DETECTOR below, which the tests import.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pipeline.masks.detector_training import DetectorTrainConfig, train_detector

TINY_DETECTOR = DetectorTrainConfig(steps=6, batch_size=2, warmup_steps=2, seed=5)


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("root", type=Path)
    parser.add_argument("ids")
    parser.add_argument("out_path", type=Path)
    parser.add_argument("checkpoint_path", type=Path)
    parser.add_argument("--checkpoint-every", type=int, default=2)
    args = parser.parse_args()
    train_detector(args.root, args.ids.split(","), TINY_DETECTOR, out_path=args.out_path,
                   checkpoint_path=args.checkpoint_path, checkpoint_every=args.checkpoint_every,
                   progress=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
