"""Benchmark: training data loading (reader + random crop + normalise + masks) against demand.

Two configurations:

- default: params.yaml's pretrain crop, batch size and workers over the rendered synthetic set
  and its mask cache (the default `dvc repro` outputs, or `--default-root/--default-masks`).
- paper: the 256x512 crop and batch 12 over a KITTI-size set (375x1242); its mask cache is
  written here from the set's obj_map (HDF5, the store's own gzip-1) unless `--paper-masks`.

For each, the samples per second of `StereoTrainingDataset` alone (one process) and of the
trainer's DataLoader (RandomSampler, drop_last, the configured workers and 0 workers), timed
after the first batch; the first batch's latency is reported apart, since the trainer's
DataLoader starts its workers anew every epoch. Demand is the training step's samples per
second from bench/results/training_step.json (bench_training_step.py): the loader keeps up when
its rate is above it. Results: bench/results/data_loading.json.

    .venv/bin/python bench/bench_data_loading.py [--batches 10] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from common import (
    PROJECT,
    TRAINING_STEP_RESULTS,
    default_device,
    machine_description,
    machine_label,
    peak_memory_mb,
    read_params,
)
from torch.utils.data import DataLoader, RandomSampler

from pipeline.datasets import make_reader
from pipeline.datasets.training import StereoTrainingDataset
from pipeline.masks.store import MaskEntry, MaskStore, write_mask_store

DEFAULT_OUTPUT = PROJECT / "bench" / "results" / "data_loading.json"
PAPER_CROP = (256, 512)
PAPER_BATCH = 12


def masks_from_obj_map(reader, path: Path) -> Path:
    """A mask cache holding each image's obj_map > 0, so the paper-size run reads real HDF5."""
    entries = {}
    for image_id in reader.ids:
        sample = reader.load(image_id)
        entries[image_id] = MaskEntry(mask=sample.foreground, boxes=np.zeros((0, 4)),
                                      scores=np.zeros(0), labels=np.zeros(0))
    return write_mask_store(path, entries, {"source": "obj_map (benchmark)"})


def dataset_rate(dataset, samples: int, repeats: int) -> dict:
    """Samples per second of dataset[i] in this process (no DataLoader)."""
    dataset[0]  # warm-up: file cache, HDF5 open
    seconds = []
    for repeat in range(repeats):
        dataset.set_epoch(repeat)  # other crops each repeat
        start = time.perf_counter()
        for index in range(samples):
            dataset[index % len(dataset)]
        seconds.append(time.perf_counter() - start)
    median = statistics.median(seconds)
    return {"samples": samples, "median_s": median, "samples_per_s": samples / median}


def loader_rate(dataset, batch_size: int, workers: int, batches: int, repeats: int,
                device: torch.device) -> dict:
    """The trainer's DataLoader: first-batch latency, and samples/s over `batches` batches
    counted from the first (steady, flattered by the workers' prefetch during the first
    batch's wait) and from the start (overall, worker start-up included: the conservative one).
    """
    first_batch, steady, overall = [], [], []
    for repeat in range(repeats):
        dataset.set_epoch(repeat)
        generator = torch.Generator().manual_seed(repeat)
        loader = DataLoader(dataset, batch_size=batch_size,
                            sampler=RandomSampler(dataset, replacement=True,
                                                  num_samples=batch_size * (batches + 1),
                                                  generator=generator),
                            num_workers=workers, drop_last=True,
                            pin_memory=device.type == "cuda")
        start = time.perf_counter()
        iterator = iter(loader)
        next(iterator)
        first = time.perf_counter()
        count = sum(1 for _ in iterator)
        end = time.perf_counter()
        first_batch.append(first - start)
        steady.append(count * batch_size / (end - first))
        overall.append((count + 1) * batch_size / (end - start))
    return {"workers": workers, "batch_size": batch_size, "batches": batches,
            "first_batch_s_median": statistics.median(first_batch),
            "steady_samples_per_s_median": statistics.median(steady),
            "samples_per_s_median": statistics.median(overall), "samples_per_s_all": overall}


def training_demand(name: str) -> dict | None:
    """The training step's samples/s for the named case of bench_training_step's results."""
    if not TRAINING_STEP_RESULTS.exists():
        return None
    report = json.loads(TRAINING_STEP_RESULTS.read_text())
    for case in report.get("steps", []):
        if case.get("name") == name and "samples_per_s" in case:
            return {"case": name, "samples_per_s": case["samples_per_s"],
                    "machine": report["machine"]["cpu_model"]}
    return None


def measure(name: str, root: Path, masks_path: Path, crop, batch_size: int, workers: int,
            demand_case: str, args, device: torch.device) -> dict:
    reader = make_reader("kitti2015", root)
    masks = MaskStore(masks_path).check(ids=reader.ids)
    dataset = StereoTrainingDataset(reader, crop_size=tuple(crop), masks=masks, seed=0)
    image_size = list(reader[0].disparity.shape)
    result = {
        "config": name, "root": str(root), "masks": str(masks_path), "image_size": image_size,
        "crop": list(crop), "batch_size": batch_size,
        "dataset": dataset_rate(dataset, args.samples, args.repeats),
        "loaders": [loader_rate(dataset, batch_size, count, args.batches, args.repeats, device)
                    for count in sorted({0, workers})],
        "demand": training_demand(demand_case),
    }
    print(f"{name} ({image_size[0]}x{image_size[1]} -> crop {crop[0]}x{crop[1]}, batch "
          f"{batch_size}): dataset alone {result['dataset']['samples_per_s']:.1f} samples/s")
    for loader in result["loaders"]:
        print(f"    DataLoader, {loader['workers']} workers: "
              f"{loader['samples_per_s_median']:.1f} samples/s overall "
              f"({loader['steady_samples_per_s_median']:.1f} after the first batch), first batch "
              f"{loader['first_batch_s_median']:.2f} s")
    if result["demand"] is not None:
        best = max(loader["samples_per_s_median"] for loader in result["loaders"])
        result["supply_over_demand"] = best / result["demand"]["samples_per_s"]
        print(f"    training step ({demand_case}) consumes "
              f"{result['demand']['samples_per_s']:.2f} samples/s: the loader supplies "
              f"{result['supply_over_demand']:.0f}x that")
    return result


def main() -> None:
    params = read_params()
    train = params["pretrain"]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--default-root", type=Path, default=PROJECT / params["data"]["pretrain"]["root"])
    parser.add_argument("--default-masks", type=Path, default=PROJECT / "data/masks/pretrain.h5")
    parser.add_argument("--paper-root", type=Path, default=Path("/tmp/kitti-size"),
                        help="a KITTI-size set (lrstereo synth --height 375 --width 1242 ...)")
    parser.add_argument("--paper-masks", type=Path, default=None,
                        help="its mask cache (default: written from obj_map into a temp file)")
    parser.add_argument("--paper-batch", type=int, default=PAPER_BATCH)
    parser.add_argument("--samples", type=int, default=48, help="samples per dataset-alone pass")
    parser.add_argument("--batches", type=int, default=30, help="batches per DataLoader pass")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workers", type=int, default=train["workers"])
    parser.add_argument("--device", default=default_device(),
                        help="only decides pin_memory, as in the trainer")
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT)
    args = parser.parse_args()

    device = torch.device(args.device)
    report = {"machine": machine_description(device), "results": []}
    print(f"machine: {machine_label(report['machine'])}")
    report["results"].append(measure(
        "default", args.default_root, args.default_masks, train["crop"], train["batch_size"],
        args.workers, f"default b{train['batch_size']}", args, device))
    with tempfile.TemporaryDirectory() as scratch:
        paper_masks = args.paper_masks
        if paper_masks is None:
            reader = make_reader("kitti2015", args.paper_root)
            paper_masks = masks_from_obj_map(reader, Path(scratch) / "masks.h5")
        report["results"].append(measure(
            "paper", args.paper_root, paper_masks, PAPER_CROP, args.paper_batch, args.workers,
            "paper b1", args, device))
    # RSS of this process (not of the workers), also on a CUDA machine: loading is CPU work
    report["peak_rss_mb"] = peak_memory_mb(torch.device("cpu"))
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
