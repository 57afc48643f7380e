"""Benchmark: the 2D features and the cost volume channels-last on the CPU, against the default layout.

The feature extractor runs its 2D convolutions channels-last where the CPU's rule says so
(AVX-512: pipeline/models/volume_layout.py, channels_last_2d_pays) and returns its features
channels-last on every CPU, from which the concatenation volume is written channels-last at
once (cost_volume.py). This script times, in one process, "channels-last" against "default
layout" whatever this CPU's rule picks:
- in the extractor, the training step and inference: the 2D convolutions in either layout (the
  features returned channels-last in both);
- in the volume case: the volume written channels-last from channels-last features against
  written in the default layout from default-layout features and then copied into
  channels-last, as the 3D convolutions take it (the code before section 20).

Cases, the two contenders alternating (the order flips every repeat), one warm-up each,
medians of `--repeats`:
- the paper network's feature extractor (width 32) alone, forward + backward of a left and a
  right 256x512 image;
- the cost volume (48 levels of the paper's 1/4 features) and dres0's first Conv3d 64->32,
  forward + backward;
- the paper network's (width 32, 3 hourglasses, maxdisp 192) training step at 256x512, batch 1
  and 2 in fp32 and, on a CPU with bf16 in hardware, batch 1 under bf16 autocast (forward, the
  project's loss `disp+fgbg`, backward, Adam; random batch);
- inference of one 375x1242 pair (`predict_disparity`, fp32) of the paper network and of the
  default one (its trained weights when models/finetune/model.pt exists).
The layout changes values only by rounding: the first loss or map of both is kept.

    .venv/bin/python bench/bench_channels_last_features.py [--repeats 3]   # about 6 min
    .venv/bin/python bench/bench_channels_last_features.py --tiny          # smoke test

Results: bench/results/channels_last_features.json, or `--output` (the machine, the command,
every time).
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile
from dataclasses import asdict, replace
from pathlib import Path

import torch
import torch.nn.functional as F
from bench_inference import alternating_inference, kitti_size_pair, networks
from bench_training_step import alternating_steps, paper_case
from bench_vs_original import command_line
from common import (
    PROJECT,
    StepCase,
    alternate,
    machine_description,
    read_params,
    write_report,
)

from pipeline.machine import cpu_flags
from pipeline.models import feature_extraction
from pipeline.models.cost_volume import build_concat_cost_volume
from pipeline.models.feature_extraction import FeatureExtraction
from pipeline.models.volume_layout import channels_last_on_cpu
from pipeline.runtime import NATIVE_BF16_FLAGS

CONTENDERS = ("channels-last", "default layout")
PAPER_IMAGE = (1, 3, 256, 512)
PAPER_FEATURES = (1, 32, 64, 128)  # at 1/4 resolution
PAPER_LEVELS = 48                  # maxdisp 192 / 4


def default_layout_volume(left, right, num_levels):
    """The earlier construction: the volume in the default layout, then copied channels-last."""
    return channels_last_on_cpu(build_concat_cost_volume(left, right, num_levels))


@contextlib.contextmanager
def layout(contender: str):
    """The feature extractor's 2D convolutions channels-last or in the default layout, whatever
    this CPU's rule (volume_layout.channels_last_2d_pays) picks; the features are returned
    channels-last in both, so the volume is written alike."""
    rule = feature_extraction.channels_last_2d_pays
    feature_extraction.channels_last_2d_pays = lambda device: (
        device.type == "cpu" and contender == "channels-last")
    try:
        yield
    finally:
        feature_extraction.channels_last_2d_pays = rule


def with_ratio(result: dict) -> dict:
    median = result["median_s"]
    result["default_over_channels_last"] = median["default layout"] / median["channels-last"]
    return result


def features_case(repeats: int, image_shape=PAPER_IMAGE, width: int = 32) -> dict:
    torch.manual_seed(0)
    extractor = FeatureExtraction(width).train()
    left, right = torch.randn(image_shape), torch.randn(image_shape)

    def forward_backward() -> float:
        extractor.zero_grad(set_to_none=True)
        loss = extractor(left).square().mean() + extractor(right).mean()
        loss.backward()
        return float(loss.detach())

    result = with_ratio(alternate(dict.fromkeys(CONTENDERS, forward_backward), repeats, layout))
    return {"kind": "feature extraction forward + backward, left and right",
            "name": f"width {width}, images {image_shape}", **result}


def volume_case(repeats: int, feature_shape=PAPER_FEATURES, num_levels=PAPER_LEVELS) -> dict:
    torch.manual_seed(0)
    left, right = torch.randn(feature_shape), torch.randn(feature_shape)
    channels = feature_shape[1]
    weight = torch.randn(channels, 2 * channels, 3, 3, 3).contiguous(
        memory_format=torch.channels_last_3d)

    def forward_backward(contender: str) -> float:
        # the features as each contender's extractor returns them
        left_in, right_in = (left, right) if contender == "default layout" else (
            channels_last_on_cpu(left), channels_last_on_cpu(right))
        left_in, right_in = left_in.requires_grad_(), right_in.requires_grad_()
        if contender == "default layout":
            volume = default_layout_volume(left_in, right_in, num_levels)
        else:
            volume = build_concat_cost_volume(left_in, right_in, num_levels, channels_last=True)
        loss = F.conv3d(volume, weight, padding=1).square().mean()
        loss.backward()
        return float(loss.detach())

    functions = {contender: (lambda contender=contender: forward_backward(contender))
                 for contender in CONTENDERS}
    result = with_ratio(alternate(functions, repeats, lambda contender: contextlib.nullcontext()))
    return {"kind": "cost volume + Conv3d 64->32 forward + backward",
            "name": f"features {feature_shape}, {num_levels} levels", **result}


def training_case(case: StepCase, repeats: int) -> dict:
    result = with_ratio(alternating_steps(case, CONTENDERS, layout, repeats))
    return {"kind": "training step", **asdict(case), **result}


def inference_case(name: str, model, left, right, repeats: int) -> dict:
    result = with_ratio(alternating_inference(model, left, right, CONTENDERS, layout, repeats))
    return {"kind": "inference 375x1242", "name": name, "precision": "fp32", **result}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--tiny", action="store_true",
                        help="smoke test: small features and volume, a small network's step at "
                             "batch 2, no inference, written to the temp folder")
    parser.add_argument("--output", type=Path, default=PROJECT / "bench" / "results" /
                        "channels_last_features.json")
    args = parser.parse_args()
    repeats = 1 if args.tiny else args.repeats
    # bench_training_step's case builder reads these two attributes
    settings = argparse.Namespace(params=read_params(), paper_crop=[256, 512])
    if args.tiny:  # the paper's crop (the smallest its pyramid pooling takes), a small network
        results = [features_case(repeats, image_shape=(2, 3, 256, 256), width=8),
                   volume_case(repeats, feature_shape=(1, 8, 16, 32), num_levels=12)]
        steps = [replace(paper_case(settings, batch=2, loss_variant="disp+fgbg"),
                         name="paper crop b2, width 8, maxdisp 48", width=8, maxdisp=48,
                         crop=(256, 256))]
    else:
        results = [features_case(repeats), volume_case(repeats)]
        steps = [replace(paper_case(settings, batch=batch, loss_variant="disp+fgbg",
                                    precision=precision), name=f"paper b{batch} {precision}")
                 for batch, precision in ((1, "fp32"), (2, "fp32"), (1, "bf16"))
                 if precision == "fp32" or cpu_flags(NATIVE_BF16_FLAGS)]
    results += [training_case(case, repeats) for case in steps]
    if not args.tiny:
        left, right, _ = kitti_size_pair()
        for name, (model, _) in networks().items():
            results.append(inference_case(name, model, left, right, repeats))
    for result in results:
        median = result["median_s"]
        print(f"{result['kind']}, {result['name']}: channels-last {median['channels-last']:.3f} s, "
              f"default layout {median['default layout']:.3f} s: "
              f"{result['default_over_channels_last']:.2f}x")
    output = Path(tempfile.gettempdir()) / args.output.name if args.tiny else args.output
    write_report(output,
                 {"machine": machine_description(), "command": command_line(),
                  "results": results})


if __name__ == "__main__":
    main()
