"""Benchmark: where one training step's time goes, by operator, for ours and the original.

Issue 14 asks how far the fp32 step is from this CPU's limit; bench_vs_original.py gives the
total, this script the parts. One warm-up step, `--steps` steps timed plainly, then as many under
torch.profiler (CPU activities, input shapes recorded); each operator's self time per step is
filed in a category by its name and the rank of its first input (a 5D input is the 3D cost
aggregation, a 4D one the 2D feature extraction). The profiler adds its own overhead, so the
operators' total is above the plain step time beside it: read the shares, not the seconds.

    .venv/bin/python bench/profile_step.py [--precision fp32|bf16] [--original] [--batch 1]
                                           [--size 256 512]
    .venv/bin/python bench/profile_step.py --tiny     # smoke test, 256x256 / maxdisp 48

Results: bench/results/profile_step_<precision>[_<H>x<W>][_b<batch>].json (the machine, the command, the plain
step times, each category's seconds and share, the 25 largest operators).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import torch
from bench_vs_original import (
    ORIGINAL_CODE,
    PAPER_CASE,
    TINY_CASE,
    VsCase,
    build_ours,
    build_pair,
    command_line,
    make_step,
    random_inputs,
)
from common import PROJECT, machine_description, write_report
from torch.profiler import ProfilerActivity, profile

# (category, operator-name fragments): the first category with a fragment in the name wins.
CATEGORIES = (
    # oneDNN's and PyTorch's own ("slow_conv3d", used for small volumes at batch 1) kernels
    ("convolution backward", ("convolution_backward", "conv3d_backward",
                              "conv_transpose3d_backward")),
    ("convolution forward", ("conv",)),
    ("batch norm", ("batch_norm",)),
    ("ReLU", ("relu", "threshold")),
    ("matrix products (upsampling)", ("bmm", "mm", "matmul", "addmm")),
    ("softmax and regression", ("softmax", "sum", "mul")),
    ("optimizer", ("_foreach", "adam", "sqrt", "lerp", "addcdiv", "addcmul")),
    ("copies and layout", ("copy_", "clone", "contiguous", "cat", "pad", "flip", "to")),
    ("elementwise", ("add", "sub", "div", "where", "fill", "zero", "smooth_l1", "index")),
)


def category_of(name: str, input_rank: int | None) -> str:
    if name.startswith("autograd::"):
        return "autograd engine"  # its own bookkeeping around each backward function
    short = name.removeprefix("aten::").lower()
    for category, fragments in CATEGORIES:
        if any(fragment in short for fragment in fragments):
            if category.startswith(("convolution", "batch norm", "ReLU")) and input_rank:
                return f"{category}, {'3D' if input_rank == 5 else '2D'}"
            return category
    return "other"


def profile_step(model, case: VsCase, precision: str, steps: int) -> dict:
    """Per-step seconds of each operator over `steps` profiled steps, and the median of as
    many unprofiled steps (after a warm-up step, in which oneDNN picks its kernels)."""
    inputs = random_inputs(case, torch.device("cpu"))
    step = make_step(model, case.maxdisp, precision)
    step(inputs)
    unprofiled = []
    for _ in range(steps):
        start = time.perf_counter()
        step(inputs)
        unprofiled.append(time.perf_counter() - start)
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as profiler:
        for _ in range(steps):
            step(inputs)
    operators = []
    for event in profiler.key_averages(group_by_input_shape=True):
        shapes = [shape for shape in event.input_shapes if shape]
        operators.append({
            "name": event.key,
            "input_rank": len(shapes[0]) if shapes else None,
            "self_s": event.self_cpu_time_total / 1e6 / steps,
        })
    return {"step_s": statistics.median(unprofiled), "all_step_s": unprofiled,
            "operators": operators}


def summarise(profiled: dict) -> dict:
    operators = profiled["operators"]
    total = sum(operator["self_s"] for operator in operators)
    by_category: dict[str, float] = defaultdict(float)
    by_operator: dict[tuple[str, int | None], float] = defaultdict(float)
    for operator in operators:
        by_category[category_of(operator["name"], operator["input_rank"])] += operator["self_s"]
        by_operator[operator["name"], operator["input_rank"]] += operator["self_s"]
    categories = sorted(by_category.items(), key=lambda item: -item[1])
    largest = sorted(by_operator.items(), key=lambda item: -item[1])[:25]
    return {
        "step_s": profiled["step_s"],
        "all_step_s": profiled["all_step_s"],
        "profiled_s": total,
        "categories": [{"category": name, "self_s": seconds, "share": seconds / total}
                       for name, seconds in categories],
        "largest_operators": [{"name": name, "input_rank": rank, "self_s": seconds,
                               "share": seconds / total} for (name, rank), seconds in largest],
    }


def print_summary(label: str, summary: dict) -> None:
    print(f"\n{label}: {summary['step_s']:.2f} s per step unprofiled (median), "
          f"{summary['profiled_s']:.2f} s of operator self time per step under the profiler")
    for row in summary["categories"]:
        print(f"  {row['category']:<34} {row['self_s']:7.2f} s  {100 * row['share']:5.1f} %")


def parse_args():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--precision", choices=("fp32", "bf16"), default="fp32")
    parser.add_argument("--batch", type=int, default=PAPER_CASE.batch,
                        help="another than 1 is written to profile_step_<precision>_b<batch>.json")
    parser.add_argument("--size", type=int, nargs=2, metavar=("H", "W"),
                        default=[PAPER_CASE.height, PAPER_CASE.width],
                        help="crop (multiples of 16); another than the paper's 256x512 is "
                             "written to profile_step_<precision>_<H>x<W>.json")
    parser.add_argument("--steps", type=int, default=2,
                        help="steps timed without and then with the profiler")
    parser.add_argument("--original", action="store_true",
                        help="profile the original network too (fp32, its own code)")
    parser.add_argument("--original-code", type=Path, default=ORIGINAL_CODE)
    parser.add_argument("--tiny", action="store_true",
                        help="smoke test at 256x256 / maxdisp 48, written to the temp folder")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    return parser.parse_args()


def main() -> None:
    args = parse_args()
    torch.set_num_threads(args.threads)
    height, width = args.size
    case = TINY_CASE if args.tiny else dataclasses.replace(PAPER_CASE, batch=args.batch,
                                                           height=height, width=width)
    paper_crop = (case.height, case.width) == (PAPER_CASE.height, PAPER_CASE.width)
    suffix = "" if args.tiny or paper_crop else f"_{case.height}x{case.width}"
    if not args.tiny and case.batch != PAPER_CASE.batch:
        suffix += f"_b{case.batch}"
    results_dir = Path(tempfile.gettempdir()) if args.tiny else PROJECT / "bench" / "results"
    report = {"machine": machine_description(), "threads": args.threads,
              "command": command_line(), "case": case.name, "precision": args.precision}

    if args.original:
        original, ours, _ = build_pair(case, torch.device("cpu"), args.original_code)
        report["original"] = summarise(profile_step(original, case, "fp32", args.steps))
        print_summary("original (fp32)", report["original"])
        del original
    else:
        torch.manual_seed(0)
        ours = build_ours(case.maxdisp).train()
    report["ours"] = summarise(profile_step(ours, case, args.precision, args.steps))
    print_summary(f"ours ({args.precision})", report["ours"])
    write_report(results_dir / f"profile_step_{args.precision}{suffix}.json", report)


if __name__ == "__main__":
    main()
