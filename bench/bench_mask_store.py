"""Benchmark: size and random read time of the mask cache per HDF5 compression.

Masks are realistic synthetic vehicle masks at KITTI size (375 x 1242): a handful of filled,
rounded car-like blobs per image, near ones large and low, far ones small near the horizon,
with ragged (noisy) borders as a detector produces. Prints medians and writes
bench/results/mask_store.json.

    .venv/bin/python bench/bench_mask_store.py [--images 200] [--reads 200]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import cv2
import h5py
import numpy as np

from pipeline.masks.store import HDF5_LIBVER, MaskEntry, write_entry

HEIGHT, WIDTH = 375, 1242
VARIANTS = {"none": (None, None), "lzf": ("lzf", None), "gzip-1": ("gzip", 1), "gzip-4": ("gzip", 4)}
RESULTS = Path(__file__).parent / "results" / "mask_store.json"


def synthetic_vehicle_mask(rng: np.random.Generator) -> np.ndarray:
    mask = np.zeros((HEIGHT, WIDTH), np.uint8)
    horizon = HEIGHT // 2
    for _ in range(rng.integers(2, 10)):
        nearness = rng.uniform(0.05, 1.0)  # 1 = close to the camera
        width = int(30 + 400 * nearness**2)
        height = int(width * rng.uniform(0.5, 0.9))
        bottom = int(horizon + (HEIGHT - horizon) * nearness)
        left = int(rng.integers(-width // 2, WIDTH - width // 2))
        top = max(bottom - height, 0)
        cv2.rectangle(mask, (left, top + height // 3), (left + width, bottom), 1, thickness=-1)
        cv2.ellipse(
            mask, (left + width // 2, top + height // 3), (width // 3, height // 3), 0, 180, 360, 1, -1
        )
    # Ragged borders: detector masks are upsampled 28 x 28 grids, not clean polygons.
    noise = rng.random((HEIGHT // 4, WIDTH // 4)).astype(np.float32)
    noise = cv2.resize(noise, (WIDTH, HEIGHT), interpolation=cv2.INTER_LINEAR)
    eroded = cv2.erode(mask, np.ones((5, 5), np.uint8))
    border = (mask > 0) & (eroded == 0)
    mask[border & (noise < 0.5)] = 0
    return mask.astype(bool)


def bench_variant(out_dir: Path, name: str, masks, reads: int, rng) -> dict:
    compression, level = VARIANTS[name]
    path = out_dir / f"masks-{name}.h5"
    start = time.perf_counter()
    with h5py.File(path, "w", libver=HDF5_LIBVER) as h5file:
        for index, mask in enumerate(masks):
            entry = MaskEntry(mask, np.zeros((0, 4)), np.zeros(0), np.zeros(0))
            write_entry(h5file, f"{index:06d}_10", entry, compression, level)
    write_seconds = time.perf_counter() - start

    read_times = []
    with h5py.File(path, "r") as h5file:
        images = h5file["images"]
        for index in rng.integers(0, len(masks), reads):
            start = time.perf_counter()
            images[f"{index:06d}_10"]["mask"][()]
            read_times.append(time.perf_counter() - start)
    return {
        "compression": name,
        "size_mb": path.stat().st_size / 1e6,
        "write_s": write_seconds,
        "read_ms_median": 1e3 * statistics.median(read_times),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=200)
    parser.add_argument("--reads", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--work-dir", type=Path, default=Path("/tmp/bench_mask_store"))
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    masks = [synthetic_vehicle_mask(rng) for _ in range(args.images)]
    foreground_share = float(np.mean([mask.mean() for mask in masks]))
    args.work_dir.mkdir(parents=True, exist_ok=True)

    results = []
    for name in VARIANTS:
        runs = [bench_variant(args.work_dir, name, masks, args.reads, rng) for _ in range(args.repeats)]
        result = {
            "compression": name,
            "size_mb": runs[0]["size_mb"],
            "write_s_median": statistics.median(run["write_s"] for run in runs),
            "read_ms_median": statistics.median(run["read_ms_median"] for run in runs),
        }
        results.append(result)
        print(
            f"{name:7s} size {result['size_mb']:8.2f} MB  write {result['write_s_median']:6.3f} s  "
            f"random read {result['read_ms_median']:6.3f} ms (median of {args.repeats})"
        )
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    report = {
        "images": args.images,
        "height": HEIGHT,
        "width": WIDTH,
        "foreground_share": foreground_share,
        "reads_per_variant": args.reads,
        "repeats": args.repeats,
        "results": results,
    }
    RESULTS.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
