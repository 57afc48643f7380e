"""Benchmark: the masks stage's detector, images per second for each backbone at KITTI size.

For each arch of `pipeline.masks.detector.ARCHS`, runs `predict_masks` (detection, score and
class filtering, union mask) over `--images` left images of a KITTI-size set, in batches of
the masks stage's batch size, at the images' own size (as stages/masks.py sets min/max size).
Each arch runs in a fresh process: its own peak memory. The median of `--repeats` passes over
the images after one warm-up batch. Results: bench/results/detector.json.

Weights: offline builds are randomly initialised (weights=None), so a detector's number of
detections, which sets the mask head's work, is not that of a trained one. `--trained` adds a
run of a trained checkpoint (the detector stage's models/detector/model.pt, the light arch) so
that the default configuration is timed with the detections it really makes. The HDF5
cache's size and read rate were measured once (docs/WHAT-WE-TRIED.md).

Render the KITTI-size set first:

    .venv/bin/lrstereo synth --height 375 --width 1242 --focal 721.5 --baseline 0.54 --num 8 \
        --out /tmp/kitti-size
    .venv/bin/python bench/bench_detector.py --root /tmp/kitti-size [--images 4] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch
from bench_common import (
    PROJECT,
    default_device,
    machine_description,
    machine_label,
    peak_memory_mb,
    read_params,
    run_in_fresh_process,
    synchronize,
    write_report,
)

DEFAULT_OUTPUT = PROJECT / "bench" / "results" / "detector.json"


def measure_detector(arch: str, checkpoint: str | None, root: str, images: int, batch_size: int,
                     repeats: int, device_name: str, threads: int, mask_settings: dict) -> dict:
    """Images per second of one detector (run in a fresh process by the caller)."""
    from pipeline.datasets import make_reader
    from pipeline.masks.detector import build_detector, load_detector
    from pipeline.masks.label_spaces import NUM_CLASSES, foreground_labels, label_space_of
    from pipeline.masks.mask_cache_writer import predict_masks

    if threads > 0:
        torch.set_num_threads(threads)
    device = torch.device(device_name)
    reader = make_reader("kitti2015", root)
    lefts = [reader[index].left for index in range(min(images, len(reader)))]
    height, width = lefts[0].shape[:2]
    size_options = {"min_size": min(height, width), "max_size": max(height, width),
                    "box_score_thresh": mask_settings["score_threshold"]}
    if checkpoint is not None:
        detector = load_detector(checkpoint, **size_options)
    else:
        detector = build_detector(arch, NUM_CLASSES["vehicles"], weights=None, **size_options)
    detector = detector.to(device).eval()
    label_space = label_space_of(detector.roi_heads.box_predictor.cls_score.out_features)
    labels = foreground_labels(mask_settings["classes"], label_space)

    def predict(batch_images):
        return predict_masks(detector, batch_images, device, mask_settings["score_threshold"],
                             mask_settings["mask_threshold"], labels)

    batches = [lefts[start:start + batch_size] for start in range(0, len(lefts), batch_size)]
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    predict(batches[0])  # warm-up
    seconds, detections = [], 0
    for _ in range(repeats):
        synchronize(device)
        start = time.perf_counter()
        entries = [entry for batch in batches for entry in predict(batch)]
        synchronize(device)
        seconds.append(time.perf_counter() - start)
        detections = sum(len(entry.scores) for entry in entries)
    median = statistics.median(seconds)
    return {
        "arch": arch,
        "weights": checkpoint or "random (offline build)",
        "image_size": [height, width],
        "images": len(lefts),
        "batch_size": batch_size,
        "parameters": sum(p.numel() for p in detector.parameters()),
        "median_s_per_pass": median,
        "all_s_per_pass": seconds,
        "images_per_s": len(lefts) / median,
        "s_per_image": median / len(lefts),
        "kept_detections_per_image": detections / len(lefts),
        "peak_memory_mb": peak_memory_mb(device),
    }


def main() -> None:
    from pipeline.masks.detector import ARCHS, detector_build_options

    params = read_params()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=Path("/tmp/kitti-size"),
                        help="a KITTI-2015-layout set of KITTI-size images (see the docstring)")
    parser.add_argument("--images", type=int, default=4)
    parser.add_argument("--batch-size", type=int, default=params["masks"]["batch_size"])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--archs", nargs="+", choices=list(ARCHS), default=list(ARCHS))
    parser.add_argument("--trained", type=Path, default=PROJECT / "models/detector/model.pt",
                        help="a trained detector checkpoint to time as well (skipped if absent)")
    parser.add_argument("--device", default=default_device())
    parser.add_argument("--threads", type=int, default=0,
                        help="CPU threads for torch (0: torch's default)")
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT)
    args = parser.parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    if not (args.root / "image_2").is_dir():
        raise SystemExit(f"{args.root} holds no image_2/: render a KITTI-size set first "
                         f"(see `{Path(__file__).name} --help`)")

    device = torch.device(args.device)
    report = {"machine": machine_description(device), "root": str(args.root), "results": []}
    print(f"machine: {machine_label(report['machine'])}")
    runs = [(arch, None) for arch in args.archs]
    if args.trained.is_file():
        trained_arch = detector_build_options(args.trained)["arch"]
        runs.append((trained_arch, str(args.trained)))
    for arch, checkpoint in runs:
        result = run_in_fresh_process(measure_detector, arch, checkpoint, str(args.root),
                                      args.images, args.batch_size, args.repeats, args.device,
                                      args.threads, params["masks"])
        result = {"arch": arch, "weights": checkpoint or "random (offline build)", **result}
        report["results"].append(result)
        if "error" in result:
            print(f"{arch:>20} ({result['weights']}): {result['error']}")
            continue
        print(f"{arch:>20} ({result['weights']}): {result['images_per_s']:.2f} images/s "
              f"({result['s_per_image']:.2f} s/image at {result['image_size']}), "
              f"{result['kept_detections_per_image']:.1f} kept detections/image, "
              f"peak {result['peak_memory_mb']:.0f} MB")
    write_report(args.output, report)


if __name__ == "__main__":
    main()
