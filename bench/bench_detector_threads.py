"""Benchmark: does the detector's training step use every core? One thread against all of them.

The default run's detector stage uses about 1.8 of 2 cores (bench/README section 5: CPU over
wall time). This script runs the light Mask R-CNN's training loss forward and backward (the
stage's recipe: 4 images of the pretraining set, fp32, glibc keeping freed memory when
params.yaml's runtime says so; the optimizer's step, a small part, is left out) with 1 thread and with torch's default thread count alternating in one process, each
under torch.profiler, and reports the whole forward + backward and the self time of
torchvision's RoIAlign forward and backward (the mask and box heads' pooling), medians of
`--repeats`. Every call starts from the same weights and the same RNG seed, so both thread
counts sample the same proposals and pool the same regions: the same work. A part whose time
does not drop with more threads runs on one core.

Reads `data/synth/pretrain` (run `dvc repro` first, or `--root` a rendered synthetic set).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch
from common import PROJECT, machine_description, read_params, write_report
from torch.profiler import ProfilerActivity, profile

from pipeline.config_dicts import config_from_dict
from pipeline.datasets import make_reader
from pipeline.host_memory import keep_freed_memory
from pipeline.masks.annotations import load_detection_example
from pipeline.masks.detector import build_detector
from pipeline.masks.detector_training import (
    DetectorTrainConfig,
    build_options,
    drop_small_instances,
    to_target,
)
from pipeline.masks.mask_cache_writer import image_to_tensor

DEFAULT_OUTPUT = PROJECT / "bench/results/detector_threads.json"
# The operators of torchvision's RoIAlign, as the profiler names them.
ROI_ALIGN_OPS = {"forward": "torchvision::roi_align", "backward": "torchvision::_roi_align_backward"}


def training_examples(root: Path, count: int, config: DetectorTrainConfig) -> list:
    """The first `count` images of the synthetic set at `root`, as the detector trains on them."""
    if not root.is_dir():
        raise SystemExit(f"{root} does not exist: run `dvc repro` first or give --root a "
                         "rendered synthetic set")
    ids = make_reader("kitti2015", root).ids[:count]  # the layout the synthetic set is written in
    if len(ids) < count:
        raise SystemExit(f"{root} holds {len(ids)} images, {count} needed")
    return [drop_small_instances(load_detection_example(root, image_id), config.min_instance_area)
            for image_id in ids]


def profiled_step(model, examples, seed: int) -> dict:
    """The training loss's forward and backward under the profiler, from RNG seed `seed` (the
    proposal samplers draw on it): its wall seconds and RoIAlign's self seconds."""
    images = [image_to_tensor(example.image, "cpu") for example in examples]
    targets = [to_target(example, "cpu") for example in examples]
    torch.manual_seed(seed)
    model.zero_grad(set_to_none=True)
    with profile(activities=[ProfilerActivity.CPU]) as profiler:
        start = time.perf_counter()
        losses = model(images, targets)
        sum(losses.values()).backward()
        seconds = time.perf_counter() - start
    self_s = {part: 0.0 for part in ROI_ALIGN_OPS}
    for event in profiler.key_averages():
        for part, name in ROI_ALIGN_OPS.items():
            if event.key == name:
                self_s[part] += event.self_cpu_time_total / 1e6
    if not all(self_s.values()):  # a renamed operator would read as "takes no time"
        raise RuntimeError(f"the profile holds no {sorted(ROI_ALIGN_OPS.values())} time: has "
                           "torchvision renamed its RoIAlign operators? Update ROI_ALIGN_OPS.")
    return {"step_s": seconds, **{f"roi_align_{part}_s": value for part, value in self_s.items()}}


def main() -> None:
    params = read_params()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=PROJECT / params["data"]["pretrain"]["root"])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT)
    args = parser.parse_args()

    if params["runtime"]["keep_freed_memory"]:  # as the stage runs (stages/params.py)
        keep_freed_memory()
    recipe = {key: value for key, value in params["detector"].items() if key != "weights"}
    config = config_from_dict(DetectorTrainConfig, recipe, "detector")
    examples = training_examples(args.root, config.batch_size, config)
    torch.manual_seed(config.seed)
    model = build_detector(weights=None, **build_options(config, examples[0].image.shape))
    model.train()

    all_threads = torch.get_num_threads()
    counts = [1, all_threads]
    results = {count: [] for count in counts}
    for repeat in range(args.repeats + 1):  # the first round is the warm-up, not kept
        order = counts if repeat % 2 == 0 else list(reversed(counts))
        for count in order:
            torch.set_num_threads(count)
            step = profiled_step(model, examples, config.seed)
            if repeat:
                results[count].append(step)
    torch.set_num_threads(all_threads)

    report = {"machine": machine_description(), "root": str(args.root),
              "keep_freed_memory": bool(params["runtime"]["keep_freed_memory"]),
              "images_per_step": len(examples), "repeats": args.repeats, "threads": {}}
    for count in counts:
        medians = {key: statistics.median(step[key] for step in results[count])
                   for key in results[count][0]}
        report["threads"][str(count)] = {"median": medians, "all": results[count]}
    one, many = (report["threads"][str(count)]["median"] for count in counts)
    report["one_thread_over_all"] = {key: one[key] / many[key] for key in one if many[key] > 0}
    for key in one:
        ratio = report["one_thread_over_all"].get(key, float("nan"))
        print(f"{key:>24}: 1 thread {one[key]:.3f} s, {all_threads} threads {many[key]:.3f} s, "
              f"1-thread / {all_threads}-thread time {ratio:.2f}x")
    write_report(args.output, report)


if __name__ == "__main__":
    main()
