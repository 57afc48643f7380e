"""Benchmark: each convolution of our paper-config training step timed alone, with its FLOP rate.

bench/README section 15 finds the convolutions at 65 % of our fp32 step and as fast as the
original's, and section 16 that fusing the rest (torch.compile) buys little: the fp32 2x target
depends on the convolutions. This script says which of them run near this CPU's rate and which
do not. One forward pass of our network in train mode (gradients on, as in training) records
every Conv2d, Conv3d and ConvTranspose3d call: the layer's settings, its input's shape and
memory layout, whether the input needs a gradient. Calls of the same layer shape are grouped
(the left and right feature extractions share weights, so each of their layers is called twice
per step). Each group's layer is then timed alone: forward, and forward + backward with a
random output gradient, medians of `--repeats` after a warm-up, in the layout the network gives
it. FLOPs from torch.utils.flop_counter (forward + backward); the rate is set against a
4096x4096 matmul's (bench_vs_original.matmul_gflops), this CPU's practical fp32 peak. Each 3D
layer is also timed on a channels-last input against one in the default layout, alternating,
as the plain PyTorch layer (what the layout alone is worth to it).

    .venv/bin/python bench/bench_conv_layers.py [--repeats 3]   # about 2 min, paper config fp32
    .venv/bin/python bench/bench_conv_layers.py --tiny          # smoke test, 256x256 / maxdisp 48

Results: bench/results/conv_layers.json, or `--output` (the machine, the command, every group's figures).
"""

from __future__ import annotations

import argparse
import copy
import statistics
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from bench_vs_original import (
    PAPER_CASE,
    TINY_CASE,
    VsCase,
    build_ours,
    command_line,
    matmul_gflops,
    random_inputs,
)
from common import PROJECT, machine_description, write_report
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

CONVOLUTIONS = (nn.Conv2d, nn.Conv3d, nn.ConvTranspose3d)


@dataclass(frozen=True)
class ConvCall:
    """One convolution call of the network's forward pass: what its time depends on."""

    kind: str                     # Conv2d, Conv3d, ConvTranspose3d
    in_channels: int
    out_channels: int
    kernel_size: tuple
    stride: tuple
    padding: tuple
    dilation: tuple
    input_shape: tuple
    channels_last: bool           # the input's memory layout
    input_requires_grad: bool     # False for the first layer (the images need no gradient)

    @property
    def label(self) -> str:
        size = "x".join(str(s) for s in self.input_shape[2:])
        stride = "" if set(self.stride) == {1} else f" s{self.stride[0]}"
        dilation = "" if set(self.dilation) == {1} else f" d{self.dilation[0]}"
        layout = "" if self.channels_last else " (NC..)" if len(self.input_shape) == 5 else ""
        return (f"{self.kind} {self.in_channels}->{self.out_channels} k{self.kernel_size[0]}"
                f"{stride}{dilation} at {size}{layout}")


def channels_last_format(rank: int) -> torch.memory_format:
    """The channels-last memory format of a 5D (volume) or 4D (image) tensor."""
    return torch.channels_last_3d if rank == 5 else torch.channels_last


def call_of(module: nn.Module, inputs: torch.Tensor) -> ConvCall:
    layout = channels_last_format(inputs.dim())
    return ConvCall(
        # the base class: ours are subclasses that also set the output's layout (volume_layout)
        kind=next(base.__name__ for base in CONVOLUTIONS if isinstance(module, base)),
        in_channels=module.in_channels,
        out_channels=module.out_channels, kernel_size=tuple(module.kernel_size),
        stride=tuple(module.stride), padding=tuple(module.padding),
        dilation=tuple(module.dilation), input_shape=tuple(inputs.shape),
        # a tensor that is both (one channel) counts as the default layout
        channels_last=inputs.is_contiguous(memory_format=layout) and not inputs.is_contiguous(),
        input_requires_grad=inputs.requires_grad)


def record_convolutions(model: nn.Module, case: VsCase) -> dict[ConvCall, tuple[nn.Module, int]]:
    """Every convolution call of one train-mode forward pass: call -> (a module, calls)."""
    groups: dict[ConvCall, tuple[nn.Module, int]] = {}

    def record(module, args, output):
        call = call_of(module, args[0])
        first, count = groups.get(call, (module, 0))
        groups[call] = (first, count + 1)

    hooks = [m.register_forward_hook(record) for m in model.modules()
             if isinstance(m, CONVOLUTIONS)]
    inputs = random_inputs(case, torch.device("cpu"))
    try:
        model.train()
        model(inputs["left"], inputs["right"])  # gradients on: inputs know if they need one
    finally:
        for hook in hooks:
            hook.remove()
    return groups


def time_call(call: ConvCall, module: nn.Module, repeats: int) -> dict:
    """Forward and forward + backward of `module` alone on a random input shaped as `call`."""
    module = copy.deepcopy(module)
    layout = (channels_last_format(len(call.input_shape)) if call.channels_last
              else torch.contiguous_format)
    inputs = torch.randn(call.input_shape).contiguous(memory_format=layout)
    inputs.requires_grad_(call.input_requires_grad)
    with torch.no_grad():
        output_gradient = torch.randn_like(module(inputs))

    def forward_backward():
        module.zero_grad(set_to_none=True)
        inputs.grad = None
        module(inputs).backward(output_gradient)

    def forward():
        with torch.no_grad():
            module(inputs)

    seconds = {}
    for name, function in (("forward", forward), ("forward_backward", forward_backward)):
        function()  # warm-up: oneDNN builds its kernel for the shape
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            function()
            times.append(time.perf_counter() - start)
        seconds[name] = statistics.median(times)
    with FlopCounterMode(display=False) as counter:
        forward_backward()
    flops = int(counter.get_total_flops())
    return {"forward_s": seconds["forward"], "forward_backward_s": seconds["forward_backward"],
            "flops": flops, "gflops_per_s": flops / seconds["forward_backward"] / 1e9}


def layout_comparison(call: ConvCall, module: nn.Module, repeats: int) -> dict:
    """A 3D layer's forward + backward on a channels-last input against one in the default
    layout, alternating (the order flips every repeat): the plain PyTorch layer's forward,
    without our conversion of its output (pipeline.models.volume_layout)."""
    module = copy.deepcopy(module)
    plain_forward = next(base for base in CONVOLUTIONS if isinstance(module, base)).forward
    source = torch.randn(call.input_shape)
    cases = {}
    for name, layout in (("channels_last", torch.channels_last_3d),
                         ("default_layout", torch.contiguous_format)):
        inputs = source.clone().contiguous(memory_format=layout)
        inputs.requires_grad_(call.input_requires_grad)
        with torch.no_grad():
            output_gradient = torch.randn_like(plain_forward(module, inputs))
        cases[name] = (inputs, output_gradient)

    def forward_backward(name):
        inputs, output_gradient = cases[name]
        module.zero_grad(set_to_none=True)
        inputs.grad = None
        plain_forward(module, inputs).backward(output_gradient)

    seconds = {name: [] for name in cases}
    for name in cases:
        forward_backward(name)  # warm-up
    for repeat in range(repeats):
        for name in (list(cases) if repeat % 2 == 0 else list(reversed(cases))):
            start = time.perf_counter()
            forward_backward(name)
            seconds[name].append(time.perf_counter() - start)
    medians = {name: statistics.median(times) for name, times in seconds.items()}
    return {"channels_last_s": medians["channels_last"],
            "default_layout_s": medians["default_layout"],
            "default_over_channels_last": medians["default_layout"] / medians["channels_last"]}


def measure(case: VsCase, repeats: int) -> dict:
    torch.manual_seed(0)
    model = build_ours(case.maxdisp)
    groups = record_convolutions(model, case)
    peak = matmul_gflops(torch.device("cpu"))
    rows = []
    for call, (module, count) in groups.items():
        timing = time_call(call, module, repeats)
        row = {"layer": call.label, **asdict(call), "calls_per_step": count, **timing,
               "step_s": count * timing["forward_backward_s"],
               "share_of_peak": timing["gflops_per_s"] / peak["gflops"]}
        if len(call.input_shape) == 5:
            row["layouts"] = layout_comparison(call, module, repeats)
        rows.append(row)
    rows.sort(key=lambda row: row["step_s"], reverse=True)
    return {"case": case.name, "precision": "fp32", "matmul_peak": peak, "layers": rows,
            "calls_per_step": sum(row["calls_per_step"] for row in rows),
            "step_s": sum(row["step_s"] for row in rows),
            "flops_per_step": sum(row["calls_per_step"] * row["flops"] for row in rows)}


def print_table(result: dict) -> None:
    peak = result["matmul_peak"]["gflops"]
    print(f"{result['case']}, fp32; matmul peak {peak:.0f} GFLOP/s")
    print(f"{'layer':48s} {'calls':>5s} {'fwd+bwd s':>9s} {'s/step':>7s} {'GFLOP/s':>8s} "
          f"{'peak':>5s} {'default layout / channels-last':>31s}")
    for row in result["layers"]:
        layouts = row.get("layouts")
        ratio = f"{layouts['default_over_channels_last']:.2f}x" if layouts else "-"
        print(f"{row['layer']:48s} {row['calls_per_step']:5d} {row['forward_backward_s']:9.3f} "
              f"{row['step_s']:7.3f} {row['gflops_per_s']:8.0f} {row['share_of_peak']:5.0%} "
              f"{ratio:>31s}")
    rate = result["flops_per_step"] / result["step_s"] / 1e9
    print(f"all {result['calls_per_step']} calls: {result['step_s']:.2f} s per step timed alone, "
          f"{rate:.0f} GFLOP/s ({rate / peak:.0%} of the peak)")


def parse_args():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--tiny", action="store_true",
                        help="smoke test at 256x256 / maxdisp 48, written to the temp folder")
    parser.add_argument("--output", type=Path,
                        help="the JSON file (default: bench/results/conv_layers.json)")
    return parser.parse_args()


def main() -> None:
    args = parse_args()
    torch.set_num_threads(args.threads)
    case = TINY_CASE if args.tiny else PAPER_CASE
    results_dir = Path(tempfile.gettempdir()) if args.tiny else PROJECT / "bench" / "results"
    result = measure(case, 1 if args.tiny else args.repeats)
    print_table(result)
    write_report(args.output or results_dir / "conv_layers.json",
                 {"machine": machine_description(), "threads": args.threads,
                  "command": command_line(), **result})


if __name__ == "__main__":
    main()
