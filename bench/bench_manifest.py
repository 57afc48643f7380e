"""Benchmark: what fingerprinting a training phase's inputs costs.

A training phase hashes its inputs before it trains (pipeline.fingerprint.training_inputs):
the image ids, every sample file's name, size and sha256, and the mask cache. This times that on a dataset (default: the pretraining set of the default run) and,
for scale, one training epoch's worth of sample loading (reading and decoding the same files).
Each measure is the median of `--repeats` passes after one warm-up pass (the files are in
the page cache then, as they are when a stage starts right after the one that wrote them).

    python bench/bench_manifest.py [--root data/synth/pretrain] [--masks data/masks/pretrain.h5]

Writes bench/results/manifest.json with the machine's CPU.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from common import PROJECT, machine_description, machine_label, median_time

from pipeline.datasets import make_reader
from pipeline.fingerprint import training_inputs

DEFAULT_OUTPUT = PROJECT / "bench" / "results" / "manifest.json"


def median_seconds(function, repeats: int) -> float:
    """Seconds per call of `function` on the CPU: the median of `repeats`, after one warm-up."""
    return median_time(function, repeats, torch.device("cpu"))["median_s"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=PROJECT / "data/synth/pretrain")
    parser.add_argument("--masks", type=Path, default=PROJECT / "data/masks/pretrain.h5")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUTPUT)
    args = parser.parse_args()

    reader = make_reader("kitti2015", args.root)
    files = [path for image_id in reader.ids for path in reader.files(image_id)]
    data_bytes = sum(path.stat().st_size for path in files)
    fingerprint = median_seconds(lambda: training_inputs(reader, args.masks), args.repeats)
    loading = median_seconds(lambda: [reader.load(image_id) for image_id in reader.ids], 1)
    result = {
        "machine": machine_description(torch.device("cpu")),
        "command": "python bench/bench_manifest.py",
        "dataset": str(args.root.relative_to(PROJECT) if args.root.is_relative_to(PROJECT)
                       else args.root),
        "samples": len(reader),
        "files": len(files) + 1,
        "megabytes": round((data_bytes + args.masks.stat().st_size) / 1e6, 1),
        "fingerprint_seconds_median": round(fingerprint, 3),
        "load_every_sample_once_seconds": round(loading, 3),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"{machine_label(result['machine'])}: {result['samples']} samples, {result['files']} "
          f"files, {result['megabytes']} MB: fingerprint {fingerprint:.2f} s (median of "
          f"{args.repeats}); reading every sample once {loading:.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
