"""Benchmark: the cost aggregation's first 3D convolution without the concatenated volume.

Issue 14's idea, tested: the first Conv3d (2C -> C channels, 3x3x3, `dres0.0.0`) is linear in
the concatenation volume, whose level d holds the left features at x and the right ones at
x - d (both zero for x < d). So its output can be made from 2D convolutions of the two feature
maps, shifted per level and masked, without building the 2C-channel volume:

- left half: for each level tap a, K_a (the kernel's level-slice a as a 3x3 conv) counts where
  the tapped level d + a has a partner for every column tap (x >= d + a); at x = d + a the
  column tap -1 reads a zero (subtract P_{a,-1}, the kernel's left column alone) and at
  x = d + a - 1 only the tap +1 reads a value (add P_{a,+1});
- right half: S_a (the level-slice a of the right-feature kernel as a 3x3 conv) read at
  column x - (d + a) (the unfold of pipeline.models.cost_volume, of C output channels instead
  of 2C input ones), less the tap +1 at x = W - 1, which reads a column outside the volume;
- levels d + a outside 0..L-1 are the convolution's zero padding.

The script checks that this equals conv3d(build_concat_cost_volume(...)) in float64 (values
and all three gradients) and times forward + backward of both at the paper's feature size
(C 32, 64x128 features of a 256x512 crop, 48 levels, batch 1), alternating in one process.
It is not used by the network: in eager PyTorch on the CPU its masked broadcasts and shifted
views over (C, L, H, W) cost more than the convolution they replace (bench/README.md, 12).

    .venv/bin/python bench/bench_first_conv.py [--repeats 5]     # about 1 min on 2 cores
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from common import PROJECT, machine_description, machine_label, write_report

from pipeline.models.cost_volume import build_concat_cost_volume

DEFAULT_OUTPUT = PROJECT / "bench" / "results" / "first_conv.json"
TAPS = (-1, 0, 1)


def first_conv_without_volume(left: torch.Tensor, right: torch.Tensor, weight: torch.Tensor,
                              num_levels: int) -> torch.Tensor:
    """conv3d(build_concat_cost_volume(left, right, num_levels), weight, padding=1), weight
    (O, 2C, 3, 3, 3), from 2D convolutions of the (B, C, H, W) features."""
    batch, channels, height, width = left.shape
    out_channels = weight.shape[0]
    left_weight, right_weight = weight[:, :channels], weight[:, channels:]
    levels = torch.arange(num_levels, device=left.device).view(num_levels, 1)
    columns = torch.arange(width, device=left.device).view(1, width)

    def as_levels(mask: torch.Tensor) -> torch.Tensor:
        return mask.to(left.dtype).view(1, 1, num_levels, 1, width)

    out = left.new_zeros(batch, out_channels, num_levels, height, width)
    for a in TAPS:
        tapped = levels + a
        inside = (tapped >= 0) & (tapped < num_levels)
        slice_a = left_weight[:, :, a + 1]                           # (O, C, 3, 3)
        full = F.conv2d(left, slice_a, padding=1)
        left_column = F.conv2d(left, slice_a[..., :1], padding=(1, 0))[..., :width - 1]
        left_column = F.pad(left_column, (1, 0))                     # P_{a,-1}[x] reads x - 1
        right_column = F.conv2d(left, slice_a[..., 2:], padding=(1, 0))[..., 1:]
        right_column = F.pad(right_column, (0, 1))                   # P_{a,+1}[x] reads x + 1
        out = out + full.unsqueeze(2) * as_levels(inside & (columns >= tapped))
        out = out - left_column.unsqueeze(2) * as_levels(inside & (columns == tapped))
        out = out + right_column.unsqueeze(2) * as_levels(inside & (columns == tapped - 1))

        # S_a over columns u = -1 .. W-1 (u = -1: only its tap +1 reads column 0)
        shifted = F.conv2d(F.pad(right, (2, 1)), right_weight[:, :, a + 1], padding=(1, 0))
        padded = F.pad(shifted, (num_levels - 1, 0))                 # u down to -num_levels
        windows = padded.unfold(dimension=3, size=width, step=1)     # window j: u = x + j - L
        by_level = windows.flip(3)[:, :, :, :num_levels].permute(0, 1, 3, 2, 4)  # level: u = x - l
        # level d reads S_a at level d + a: shift the levels by a, zero outside 0..L-1
        if a == -1:
            out[:, :, 1:] = out[:, :, 1:] + by_level[:, :, :num_levels - 1]
        elif a == 0:
            out = out + by_level
        else:
            out[:, :, :num_levels - 1] = out[:, :, :num_levels - 1] + by_level[:, :, 1:]

        # column W - 1: the tap +1 read column W of the volume, which does not exist
        tap_plus = F.conv2d(right, right_weight[:, :, a + 1, :, 2:], padding=(1, 0))
        source = width - tapped.view(-1)                              # the right column it read
        valid = inside.view(-1) & (source >= 0) & (source < width)
        read = tap_plus[..., source.clamp(0, width - 1)] * valid.to(left.dtype)  # (B, O, H, L)
        out[..., width - 1] = out[..., width - 1] - read.permute(0, 1, 3, 2)
    return out


def with_volume(left, right, weight, num_levels):
    return F.conv3d(build_concat_cost_volume(left, right, num_levels), weight, padding=1)


def check_equal(seed: int = 0) -> dict:
    """Max abs differences in float64 over several small shapes (levels below/above width)."""
    generator = torch.Generator().manual_seed(seed)
    worst = {"output": 0.0, "grad_left": 0.0, "grad_right": 0.0, "grad_weight": 0.0}
    shapes = [(1, 2, 3, 5, 3, 2), (2, 3, 4, 6, 8, 2), (1, 4, 5, 12, 4, 3), (1, 2, 3, 5, 1, 2)]
    for batch, channels, height, width, levels, out_channels in shapes:
        def make(*shape):
            return torch.randn(*shape, generator=generator, dtype=torch.float64,
                               requires_grad=True)
        left, right = make(batch, channels, height, width), make(batch, channels, height, width)
        weight = make(out_channels, 2 * channels, 3, 3, 3)
        reference = with_volume(left, right, weight, levels)
        ours = first_conv_without_volume(left, right, weight, levels)
        upstream = torch.randn(reference.shape, generator=generator, dtype=torch.float64)
        grads_reference = torch.autograd.grad((reference * upstream).sum(), (left, right, weight))
        grads_ours = torch.autograd.grad((ours * upstream).sum(), (left, right, weight))
        worst["output"] = max(worst["output"], float((reference - ours).detach().abs().max()))
        for name, a, b in zip(("grad_left", "grad_right", "grad_weight"), grads_reference,
                              grads_ours):
            worst[name] = max(worst[name], float((a - b).abs().max()))
    return worst


def time_both(repeats: int, channels: int, height: int, width: int, levels: int) -> dict:
    torch.manual_seed(0)
    left = torch.randn(1, channels, height, width, requires_grad=True)
    right = torch.randn(1, channels, height, width, requires_grad=True)
    weight = torch.randn(channels, 2 * channels, 3, 3, 3, requires_grad=True)
    upstream = torch.randn(1, channels, levels, height, width)
    functions = {"volume_and_conv3d": with_volume, "without_volume": first_conv_without_volume}
    seconds = {name: [] for name in functions}
    for repeat in range(repeats + 1):  # the first round is the warm-up
        order = list(functions) if repeat % 2 == 0 else list(functions)[::-1]
        for name in order:
            start = time.perf_counter()
            functions[name](left, right, weight, levels).backward(upstream)
            elapsed = time.perf_counter() - start
            left.grad = right.grad = weight.grad = None
            if repeat:
                seconds[name].append(elapsed)
    medians = {name: statistics.median(values) for name, values in seconds.items()}
    return {"features": [channels, height, width], "levels": levels, "repeats": repeats,
            "median_s": medians, "all_s": seconds,
            "without_over_with": medians["without_volume"] / medians["volume_and_conv3d"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT)
    args = parser.parse_args()
    report = {"machine": machine_description(torch.device("cpu")),
              "command": f"python bench/bench_first_conv.py --repeats {args.repeats}",
              "float64_max_abs_difference": check_equal()}
    print(f"machine: {machine_label(report['machine'])}")
    print(f"float64 max abs differences: {report['float64_max_abs_difference']}")
    if max(report["float64_max_abs_difference"].values()) > 1e-9:
        raise SystemExit("bench_first_conv: the decomposition does not equal the convolution")
    report["paper_features"] = time_both(args.repeats, 32, 64, 128, 48)
    timing = report["paper_features"]
    print(f"forward + backward, median of {args.repeats}: volume + conv3d "
          f"{timing['median_s']['volume_and_conv3d']:.3f} s, without the volume "
          f"{timing['median_s']['without_volume']:.3f} s "
          f"({timing['without_over_with']:.2f}x the time)")
    write_report(args.output, report)


if __name__ == "__main__":
    main()
