"""Benchmark: seconds per full KITTI-size stereo pair (375x1242), paper network and default one.

Issue 14, item 6. What `lrstereo predict` does per pair after reading the images:
`pipeline.models.inference.predict_disparity` (ImageNet normalisation, zero padding to
384x1248, eval-mode forward under no_grad, crop back), for

- the paper's network: PSMNet width 32, 3 hourglasses, maxdisp 192 (random weights: the time
  does not depend on them);
- the default one: params.yaml's `model` section, with the trained weights of
  models/finetune/model.pt when `dvc repro` has made them (random ones otherwise),

each in fp32 and under bf16 autocast (the CPU's bf16 kernels; AMX where the CPU has it). All
four run in ONE process, alternating pair by pair (the order turns every repeat), after one
warm-up each, so a busy machine slows them alike; the median of `--repeats` is reported. The
input pair: a validation pair of the synthetic benchmark (data/synth/kitti), resized to
375x1242, or random images when the data is not there. For each network, bf16's prediction is
compared with fp32's (max and mean |difference| in px).

    .venv/bin/python bench/bench_inference.py [--repeats 5]     # ~6 min on 2 cores

Results: bench/results/inference.json.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from bench_common import PROJECT, machine_description, machine_label, read_params, write_report

DEFAULT_OUTPUT = PROJECT / "bench" / "results" / "inference.json"
KITTI_SIZE = (375, 1242)  # rows, columns of a KITTI 2015 frame
TRAINED_DEFAULT = PROJECT / "models" / "finetune" / "model.pt"
VALIDATION_PAIR = ("data/synth/kitti/image_2/000160_10.png",
                   "data/synth/kitti/image_3/000160_10.png")
PRECISIONS = ("fp32", "bf16")


def kitti_size_pair(size=KITTI_SIZE) -> tuple[np.ndarray, np.ndarray, str]:
    """(left, right, where they came from) as uint8 RGB of `size`."""
    from pipeline.io import read_image

    paths = [PROJECT / path for path in VALIDATION_PAIR]
    if all(path.is_file() for path in paths):
        images = [cv2.resize(read_image(path), (size[1], size[0]), interpolation=cv2.INTER_LINEAR)
                  for path in paths]
        return images[0], images[1], f"{VALIDATION_PAIR[0]} and its right image, resized"
    generator = np.random.default_rng(0)
    images = [generator.integers(0, 256, (*size, 3), dtype=np.uint8) for _ in range(2)]
    return images[0], images[1], "random images (data/synth/kitti not there)"


def networks() -> dict:
    """name -> (model in eval mode, where its weights came from)."""
    from pipeline.engine.stereo_prediction import load_model
    from pipeline.engine.training_config import ModelConfig, build_model

    torch.manual_seed(0)
    paper = build_model(ModelConfig(maxdisp=192, width=32, num_hourglasses=3)).eval()
    if TRAINED_DEFAULT.is_file():
        default, _ = load_model(TRAINED_DEFAULT)
        default_source = str(TRAINED_DEFAULT.relative_to(PROJECT))
    else:
        default = build_model(ModelConfig(**read_params()["model"])).eval()
        default_source = "random (models/finetune/model.pt not there)"
    return {"paper": (paper, "random"), "default": (default, default_source)}


def predict(model, left, right, precision: str) -> np.ndarray:
    from pipeline.models.inference import predict_disparity

    with torch.autocast(device_type="cpu", dtype=torch.bfloat16, enabled=precision == "bf16"):
        return predict_disparity(model, left, right, torch.device("cpu"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT)
    args = parser.parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)

    machine = machine_description(torch.device("cpu"))
    print(f"machine: {machine_label(machine)}")
    left, right, pair_source = kitti_size_pair()
    models = networks()
    variants = [(name, precision) for name in models for precision in PRECISIONS]

    first = {}
    for name, precision in variants:  # warm-up, and the predictions bf16 is compared on
        first[(name, precision)] = predict(models[name][0], left, right, precision)
    seconds = {variant: [] for variant in variants}
    for repeat in range(args.repeats):
        order = variants if repeat % 2 == 0 else variants[::-1]
        for name, precision in order:
            started = time.perf_counter()
            predict(models[name][0], left, right, precision)
            seconds[(name, precision)].append(time.perf_counter() - started)
        print(f"repeat {repeat + 1}/{args.repeats}: " + ", ".join(
            f"{name} {precision} {seconds[(name, precision)][-1]:.2f} s"
            for name, precision in variants))

    results = []
    for name, (model, source) in models.items():
        difference = np.abs(first[(name, "bf16")] - first[(name, "fp32")])
        medians = {precision: statistics.median(seconds[(name, precision)])
                   for precision in PRECISIONS}
        results.append({
            "network": name, "weights": source,
            "model": {"maxdisp": model.maxdisp, "num_hourglasses": model.num_hourglasses,
                      "parameters": sum(p.numel() for p in model.parameters())},
            "median_s": medians, "all_s": {p: seconds[(name, p)] for p in PRECISIONS},
            "fp32_over_bf16": medians["fp32"] / medians["bf16"],
            "bf16_vs_fp32_px": {"max_abs": float(difference.max()),
                                "mean_abs": float(difference.mean())},
        })
        print(f"{name}: fp32 {medians['fp32']:.2f} s, bf16 {medians['bf16']:.2f} s per pair "
              f"({medians['fp32'] / medians['bf16']:.2f}x); bf16 - fp32: max "
              f"{difference.max():.3f} px, mean {difference.mean():.4f} px")

    write_report(args.output, {
        "machine": machine, "command": f"python bench/bench_inference.py --repeats {args.repeats}",
        "size": list(KITTI_SIZE), "pair": pair_source, "results": results,
    })


if __name__ == "__main__":
    main()
