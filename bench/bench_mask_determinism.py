"""Benchmark: do the cached masks depend on the batch size or the thread count?

Runs the masks stage (`write_mask_cache`, the project's own detector code) over rendered
synthetic images under several (threads, batch size) conditions, each in a fresh process, and
compares the union masks image by image with the reference condition (1 thread, batch 1):
how many images differ, and what share of the pixels. Two conditions run twice, in separate
processes, to see whether holding threads and batch size fixed gives byte-identical cache files.

Two detectors, both the light arch at the images' own size:
- "random": random weights (seed 0), score threshold 0.0, 100 detections per image. Every
  mask probability near 0.5 is a coin flip on rounding: the worst case, as in the tests.
- "trained": `train_detector` for `--train-steps` steps on the rendered images, at the
  stage's score threshold (params masks.score_threshold, 0.2). Briefly trained, so weaker
  than the detector stage's model, but with real detections to compare.

Why batching could change results: torchvision's GeneralizedRCNNTransform stacks the images
into one zero-padded tensor (sizes rounded up to a multiple of 32; the rendered 128 x 416
images need no padding, so here padding is not the cause), and the CPU conv and matmul kernels
(oneDNN, MKL) choose their blocking and algorithm by the tensor's shape and the thread count,
so the same image's features are summed in another order. The "backbone probe" measures that
directly: the FPN features of the same images run one at a time against in one batch.

Also timed (median over `--repeats` passes, detector only): seconds per image for each batch
size, the cost of running the detector one image at a time (batch-independent masks) while
still reading and writing in batches. Results: bench/results/mask_determinism.json.

    .venv/bin/python bench/bench_mask_determinism.py [--images 16] [--train-steps 40]
"""

from __future__ import annotations

import argparse
import multiprocessing
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch
from bench_common import (
    PROJECT,
    cpu_flags,
    machine_description,
    machine_label,
    read_params,
    write_report,
)

DEFAULT_OUTPUT = PROJECT / "bench" / "results" / "mask_determinism.json"
FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile", "amx_int8")

# (name, threads, batch size). The first is the reference; "_again" repeats a condition.
CONDITIONS = [
    ("t1_b1", 1, 1),
    ("t1_b1_again", 1, 1),
    ("t1_b4", 1, 4),
    ("t1_b8", 1, 8),
    ("t2_b1", 2, 1),
    ("t2_b8", 2, 8),
    ("t2_b8_again", 2, 8),
]
# (what it shows, condition, compared with)
COMPARISONS = [
    ("repeat, 1 thread, batch 1", "t1_b1_again", "t1_b1"),
    ("repeat, 2 threads, batch 8", "t2_b8_again", "t2_b8"),
    ("batch 4 vs 1, 1 thread", "t1_b4", "t1_b1"),
    ("batch 8 vs 1, 1 thread", "t1_b8", "t1_b1"),
    ("batch 8 vs 1, 2 threads", "t2_b8", "t2_b1"),
    ("2 threads vs 1, batch 1", "t2_b1", "t1_b1"),
    ("stage default here (2 threads, batch 8) vs 1 thread, batch 1", "t2_b8", "t1_b1"),
]
TIMED_BATCH_SIZES = (1, 4, 8)


def in_fresh_process(function, *args):
    """function(*args) in a new spawned process, so torch's thread pool starts clean."""
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(function, *args).result()


def build(detector_spec: dict, image_shape):
    """The detector of `detector_spec` at the images' own size, as stages/masks.py builds it."""
    from pipeline.masks.detector import build_detector, load_detector
    from pipeline.masks.label_spaces import VEHICLE_NUM_CLASSES

    height, width = image_shape[:2]
    size = {"min_size": min(height, width), "max_size": max(height, width),
            "box_score_thresh": detector_spec["score_threshold"]}
    if detector_spec["checkpoint"] is None:
        torch.manual_seed(0)
        detector = build_detector("resnet18_fpn_light", VEHICLE_NUM_CLASSES, None, **size)
    else:
        detector = load_detector(detector_spec["checkpoint"], **size)
    return detector.eval()


def train(root: str, ids: list[str], steps: int, out_path: str) -> float:
    """Train the light detector briefly; the seconds it took."""
    from pipeline.masks.detector_training import DetectorTrainConfig, train_detector

    start = time.perf_counter()
    config = DetectorTrainConfig(steps=steps, warmup_steps=min(10, steps))
    train_detector(root, ids, config, out_path=out_path, progress=False)
    return time.perf_counter() - start


def run_condition(detector_spec: dict, root: str, threads: int, batch_size: int, out: str,
                  repeats: int, time_it: bool) -> dict:
    """The masks stage under one condition into `out`; optionally the detector's speed."""
    from pipeline.datasets import make_reader
    from pipeline.masks.detector import weights_fingerprint
    from pipeline.masks.label_spaces import foreground_labels
    from pipeline.masks.mask_cache_writer import predict_masks, write_mask_cache
    from pipeline.masks.store import cache_attrs

    torch.set_num_threads(threads)
    reader = make_reader("kitti2015", root)
    lefts = [reader[index].left for index in range(len(reader))]
    detector = build(detector_spec, lefts[0].shape)
    labels = foreground_labels(detector_spec["classes"], "vehicles")
    thresholds = {"score_threshold": detector_spec["score_threshold"], "mask_threshold": 0.5}
    attrs = cache_attrs("resnet18_fpn_light", weights_fingerprint(detector), **thresholds,
                        classes=detector_spec["classes"], label_space="vehicles")
    start = time.perf_counter()
    write_mask_cache(detector, reader, out, attrs, batch_size=batch_size,
                     foreground_labels=labels, progress=False, **thresholds)
    result = {"stage_seconds": time.perf_counter() - start}

    if time_it:
        batches = [lefts[start:start + batch_size] for start in range(0, len(lefts), batch_size)]
        predict_masks(detector, batches[0], "cpu", foreground_labels=labels, **thresholds)
        seconds = []
        for _ in range(repeats):
            start = time.perf_counter()
            for batch in batches:
                predict_masks(detector, batch, "cpu", foreground_labels=labels, **thresholds)
            seconds.append(time.perf_counter() - start)
        result["detector_s_per_image"] = statistics.median(seconds) / len(lefts)
        result["detector_s_per_image_all"] = [value / len(lefts) for value in seconds]
    return result


@torch.inference_mode()
def backbone_probe(detector_spec: dict, root: str, threads: int, batch_size: int) -> dict:
    """FPN features of the first `batch_size` images: one at a time against in one batch."""
    from pipeline.datasets import make_reader
    from pipeline.masks.mask_cache_writer import image_to_tensor

    torch.set_num_threads(threads)
    reader = make_reader("kitti2015", root)
    lefts = [reader[index].left for index in range(min(batch_size, len(reader)))]
    detector = build(detector_spec, lefts[0].shape)
    tensors = [image_to_tensor(left, "cpu") for left in lefts]
    batched = detector.transform(tensors)[0]
    batched_features = detector.backbone(batched.tensors)
    worst = {}
    for index, tensor in enumerate(tensors):
        alone = detector.transform([tensor])[0]
        alone_features = detector.backbone(alone.tensors)
        for level, features in alone_features.items():
            difference = (features[0] - batched_features[level][index]).abs().max().item()
            worst[level] = max(worst.get(level, 0.0), difference)
    return {
        "image_size": list(lefts[0].shape[:2]),
        "batched_tensor_shape": list(batched.tensors.shape),
        "padded": list(batched.tensors.shape[-2:]) != list(lefts[0].shape[:2]),
        "max_abs_feature_difference_per_level": worst,
        "mean_abs_feature_level_0": batched_features["0"].abs().mean().item(),
    }


def compare(path, reference_path) -> dict:
    """How the masks of cache `path` differ from those of `reference_path`."""
    from pipeline.masks.store import MaskStore

    store, reference = MaskStore(path), MaskStore(reference_path)
    differing_images, differing_pixels, total_pixels, foreground_pixels = 0, 0, 0, 0
    worst_image_share, instance_count_changes, max_score_difference = 0.0, 0, 0.0
    for image_id in reference.ids:
        mask, expected = store.mask(image_id), reference.mask(image_id)
        differing = int((mask != expected).sum())
        differing_images += differing > 0
        differing_pixels += differing
        total_pixels += expected.size
        foreground_pixels += int(expected.sum())
        worst_image_share = max(worst_image_share, differing / expected.size)
        scores, expected_scores = store.instances(image_id)["scores"], reference.instances(image_id)["scores"]
        if len(scores) != len(expected_scores):
            instance_count_changes += 1
        else:
            max_score_difference = max(max_score_difference,
                                       float(np.abs(scores - expected_scores).max(initial=0.0)))
    return {
        "byte_identical_file": Path(path).read_bytes() == Path(reference_path).read_bytes(),
        "images": len(reference.ids),
        "images_with_differing_masks": differing_images,
        "differing_pixel_share": differing_pixels / total_pixels,
        "differing_pixels_per_foreground_pixel": differing_pixels / max(foreground_pixels, 1),
        "worst_image_differing_pixel_share": worst_image_share,
        "images_with_another_instance_count": instance_count_changes,
        "max_score_difference_same_count": max_score_difference,
    }


def foreground_share(path) -> float:
    from pipeline.masks.store import MaskStore

    store = MaskStore(path)
    masks = [store.mask(image_id) for image_id in store.ids]
    return float(np.mean([mask.mean() for mask in masks]))


def measure_detector(name: str, detector_spec: dict, root: str, work: Path, repeats: int) -> dict:
    caches = {}
    runs = {}
    for condition, threads, batch_size in CONDITIONS:
        caches[condition] = work / f"{name}-{condition}.h5"
        # Time each (threads, batch) once; the repeats only check the bytes.
        time_it = not condition.endswith("_again")
        runs[condition] = {"threads": threads, "batch_size": batch_size, **in_fresh_process(
            run_condition, detector_spec, root, threads, batch_size, str(caches[condition]),
            repeats, time_it)}
        print(f"  {name} {condition}: stage {runs[condition]['stage_seconds']:.1f} s")
    comparisons = []
    for label, condition, reference in COMPARISONS:
        comparisons.append({"what": label, "condition": condition, "reference": reference,
                            **compare(caches[condition], caches[reference])})
        print(f"  {name} {label}: {comparisons[-1]['images_with_differing_masks']}/"
              f"{comparisons[-1]['images']} images differ, pixel share "
              f"{comparisons[-1]['differing_pixel_share']:.2e}, byte-identical "
              f"{comparisons[-1]['byte_identical_file']}")
    probes = {f"{threads}_threads": in_fresh_process(backbone_probe, detector_spec, root, threads, 8)
              for threads in (1, 2)}
    timing = {}
    for threads in (1, 2):
        per_image = {batch_size: runs[f"t{threads}_b{batch_size}"]["detector_s_per_image"]
                     for batch_size in (1, 8)}
        timing[f"{threads}_threads"] = {
            "s_per_image_batch_1": per_image[1],
            "s_per_image_batch_8": per_image[8],
            "one_image_at_a_time_cost_vs_batch_8": per_image[1] / per_image[8] - 1.0,
        }
    timing["1_threads"]["s_per_image_batch_4"] = runs["t1_b4"]["detector_s_per_image"]
    return {
        "detector": {key: value for key, value in detector_spec.items() if key != "classes"},
        "mean_foreground_share_reference": foreground_share(caches["t1_b1"]),
        "runs": runs,
        "comparisons": comparisons,
        "backbone_probe_batch_8_vs_one_at_a_time": probes,
        "detector_timing": timing,
    }


def main() -> None:
    from pipeline.datasets.synthetic import SynthConfig, render_dataset

    params = read_params()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=16, help="rendered images (128 x 416)")
    parser.add_argument("--train-steps", type=int, default=40,
                        help="training steps of the 'trained' detector (0: skip it)")
    parser.add_argument("--repeats", type=int, default=3, help="timed passes per condition")
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT)
    args = parser.parse_args()

    info = machine_description(torch.device("cpu"))
    info["cpu_flags"] = cpu_flags(FLAGS)
    print(f"machine: {machine_label(info)}, flags {info['cpu_flags']}")
    classes = params["masks"]["classes"]
    report = {"machine": info, "images": args.images, "image_size": [128, 416], "detectors": {}}
    with tempfile.TemporaryDirectory(prefix="mask-determinism-") as work:
        work = Path(work)
        root = work / "synth"
        ids = render_dataset(root, SynthConfig(num_images=args.images, seed=0), progress=False)
        specs = {"random": {"checkpoint": None, "score_threshold": 0.0, "classes": classes}}
        if args.train_steps > 0:
            checkpoint = work / "detector.pt"
            seconds = in_fresh_process(train, str(root), ids, args.train_steps, str(checkpoint))
            print(f"trained the detector for {args.train_steps} steps in {seconds:.0f} s")
            report["training"] = {"steps": args.train_steps, "seconds": seconds,
                                  "train_ids": "the same rendered images"}
            specs["trained"] = {"checkpoint": str(checkpoint),
                                "score_threshold": params["masks"]["score_threshold"],
                                "classes": classes}
        for name, spec in specs.items():
            report["detectors"][name] = measure_detector(name, spec, str(root), work, args.repeats)
            if spec["checkpoint"] is not None:
                report["detectors"][name]["detector"]["checkpoint"] = "trained here (temporary)"
    write_report(args.output, report)


if __name__ == "__main__":
    main()
