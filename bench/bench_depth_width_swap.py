"""Benchmark: batch-1 volumes convolved with depth and width swapped, against PyTorch's choice.

At batch 1 in float32 PyTorch runs a volume whose batch x channels x depth x height is at most
20480 through its own convolution kernel instead of oneDNN; pipeline/models/volume_layout.py
runs such a volume with its depth and width axes swapped, which oneDNN takes (the paper
network's 1/16 volume: two convolutions of each hourglass). This script times both in one
process: "swapped" is the code as it is; "plain" is the same code with the swap off
(volume_layout.swap_gets_onednn answering no while it runs).

Cases, the two contenders alternating (the order flips every repeat), one warm-up each,
medians of `--repeats`:
- the two 1/16-volume layers alone, forward + backward: Conv3d 64->64 and ConvTranspose3d
  64->64 (stride 2) on a (1, 64, 12, 16, 32) volume;
- the paper network's (width 32, 3 hourglasses, maxdisp 192) training step at 256x512, batch 1,
  fp32 (forward, the project's loss `disp+fgbg`, backward, Adam; random batch);
- inference of one 375x1242 pair (`predict_disparity`, fp32) of the paper network and of the
  default one (its trained weights when models/finetune/model.pt exists).
The swap changes values only by rounding: the first loss or map of both is kept.

    .venv/bin/python bench/bench_depth_width_swap.py [--repeats 3]   # about 4 min on 2 cores
    .venv/bin/python bench/bench_depth_width_swap.py --tiny          # smoke test (seconds)

Results: bench/results/depth_width_swap.json (the machine, the command, every time).
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile
from dataclasses import asdict, replace
from pathlib import Path

import torch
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

from pipeline.models import volume_layout

CONTENDERS = ("swapped", "plain")
SIXTEENTH_VOLUME = (1, 64, 12, 16, 32)  # the paper network's 1/16 volume at 256x512


@contextlib.contextmanager
def swap(contender: str):
    """The depth-width swap as it is ("swapped") or off ("plain")."""
    rule = volume_layout.swap_gets_onednn
    if contender == "plain":
        volume_layout.swap_gets_onednn = lambda volume: False
    try:
        yield
    finally:
        volume_layout.swap_gets_onednn = rule


def with_ratio(result: dict) -> dict:
    result["plain_over_swapped"] = result["median_s"]["plain"] / result["median_s"]["swapped"]
    return result


def layer_case(name: str, layer: torch.nn.Module, repeats: int) -> dict:
    torch.manual_seed(0)
    volume = torch.randn(SIXTEENTH_VOLUME).contiguous(memory_format=torch.channels_last_3d)

    def forward_backward() -> float:
        layer.zero_grad(set_to_none=True)
        out = layer(volume)
        out.square().sum().backward()
        return float(layer.weight.grad.abs().sum())

    result = with_ratio(alternate(dict.fromkeys(CONTENDERS, forward_backward), repeats, swap))
    return {"kind": "layer forward + backward", "name": name, "volume": SIXTEENTH_VOLUME,
            **result}


def training_case(case: StepCase, repeats: int) -> dict:
    result = with_ratio(alternating_steps(case, CONTENDERS, swap, repeats))
    return {"kind": "training step", **asdict(case), **result}


def inference_case(name: str, model, left, right, repeats: int) -> dict:
    result = with_ratio(alternating_inference(model, left, right, CONTENDERS, swap, repeats))
    return {"kind": "inference 375x1242", "name": name, "precision": "fp32", **result}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--tiny", action="store_true",
                        help="smoke test: the two layers and a small network's step at batch 1, "
                             "no inference, written to the temp folder")
    args = parser.parse_args()
    repeats = 1 if args.tiny else args.repeats
    results = [
        layer_case("Conv3d 64->64", volume_layout.ChannelsLastConv3d(64, 64, 3, padding=1),
                   repeats),
        layer_case("ConvTranspose3d 64->64, stride 2", volume_layout.ChannelsLastConvTranspose3d(
            64, 64, 3, padding=1, output_padding=1, stride=2), repeats),
    ]
    # bench_training_step's case builder reads these two attributes
    settings = argparse.Namespace(params=read_params(), paper_crop=[256, 512])
    paper = replace(paper_case(settings, batch=1, loss_variant="disp+fgbg"), name="paper b1 fp32")
    if args.tiny:  # the paper's crop (the smallest its pyramid pooling takes), a small network
        paper = replace(paper, name="paper crop b1, width 8, maxdisp 48", width=8, maxdisp=48)
    results.append(training_case(paper, repeats))
    if not args.tiny:
        left, right, _ = kitti_size_pair()
        for name, (model, _) in networks().items():
            results.append(inference_case(name, model, left, right, repeats))
    for result in results:
        median = result["median_s"]
        print(f"{result['kind']}, {result['name']}: swapped {median['swapped']:.3f} s, plain "
              f"{median['plain']:.3f} s: {result['plain_over_swapped']:.2f}x")
    results_dir = Path(tempfile.gettempdir()) if args.tiny else PROJECT / "bench" / "results"
    write_report(results_dir / "depth_width_swap.json",
                 {"machine": machine_description(), "command": command_line(),
                  "results": results})


if __name__ == "__main__":
    main()
