"""Benchmark: the original PSMNet network code against this project's, one training step each.

The figure of record for speed (issue 14). The original network (JiaRenChang/PSMNet,
models/stackhourglass.py, MIT) is imported at run time from `../shared/anchors/psmnet-official`
next to the repository (`--original-code`); it is never copied into the project. Ours is
`pipeline.models.PSMNet(maxdisp, width=32, num_hourglasses=3)`: the same module names, so the
original's random weights load into it with `load_state_dict(strict=True)` (checked), and both
start from identical weights. Our default align_corners=False is what the original's
`F.upsample` calls mean in today's PyTorch (tests/test_published_weights.py: with the
published weights ours gives the original's maps within 1e-2 px: 2.7e-3 px today).

Training step, the same for both: forward in train mode (three outputs), PSMNet's loss
(smooth-L1 over pixels with 0 < gt < maxdisp, weights 0.5 / 0.7 / 1.0, as its main.py),
backward, an Adam step (each model its own Adam, lr 1e-3, betas 0.9 / 0.999). Inputs: random
images and a random valid disparity map, the same tensors for both and for every step.

Timing: both models in ONE process, alternating step by step (the order flips every repeat),
so that a busy machine slows both alike; one warm-up step each, then `--repeats` timed
alternations; the median of each. The ratio original / ours comes with a 95 % t interval over
the alternations: each alternation's two adjacent steps give one ratio, and the interval is
that of the mean log ratio, exponentiated (study.statistics.log_ratio_interval), so a target
such as 2x holds only when the interval's lower end clears it. The warm-up step also checks that both compute the same
thing: its loss and its final disparity map, original against ours.

Peak memory: one process cannot tell the two apart, so each model gets a fresh process that
imports, builds that model alone and runs 2 steps, all before the timing (from a parent that
holds little): on the CPU its own peak RSS, VmHWM (ru_maxrss, recorded too, would start at the
parent's RSS: Linux keeps it across execve), with the baseline after imports;
torch.cuda.max_memory_allocated on CUDA.

FLOPs (unless --no-flops): one training step under torch.utils.flop_counter.FlopCounterMode
(convolutions and matmuls, forward and backward; the Adam update is not counted), and the
fraction of this device's fp32 peak it reaches, the peak taken as a 4096x4096 matmul's GFLOP/s.

    .venv/bin/python bench/bench_vs_original.py [--repeats 5] [--batches 1 2]   # ~15 min, 2 cores
    .venv/bin/python bench/bench_vs_original.py --tiny    # smoke test, 256x256 / maxdisp 48

Results: bench/results/vs_original.json (the machine, the command, every step time). The
two networks, the step, the alternation and the memory processes are in
bench/bench_common.py, which bench_scaling.py and device_check.py use too.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import torch
from bench_common import (
    ORIGINAL_CODE,
    ORIGINAL_COMMIT,
    OUR_VARIANTS,
    OURS_BF16,
    PROJECT,
    VsCase,
    command_line,
    default_device,
    device_with_threads,
    machine_description,
    machine_label,
    measure_case,
    memory_of_both,
    timed,
    write_report,
)

from pipeline.host_memory import keep_freed_memory

DEFAULT_OUTPUT = PROJECT / "bench" / "results" / "vs_original.json"
PAPER_CASE = VsCase(height=256, width=512, maxdisp=192, batch=1)
# The smoke tests' case: 256 x 256 is the smallest input the original takes (its SPP pools
# 64-px windows at 1/4); there a batch of 1 leaves one value per channel for the SPP's
# BatchNorm, which fails in train mode: batch 2.
TINY_CASE = VsCase(height=256, width=256, maxdisp=48, batch=2)


def matmul_gflops(device: torch.device, size: int = 4096, repeats: int = 5,
                  dtype: torch.dtype = torch.float32) -> dict:
    """GFLOP/s of a size x size matmul in `dtype` (the device's practical peak for it)."""
    a = torch.randn(size, size, device=device, dtype=dtype)
    b = torch.randn(size, size, device=device, dtype=dtype)
    torch.matmul(a, b)  # warm-up
    seconds = [timed(lambda: torch.matmul(a, b), device)[0] for _ in range(repeats)]
    median = statistics.median(seconds)
    return {"size": size, "dtype": str(dtype).removeprefix("torch."), "median_s": median,
            "all_s": seconds,
            "gflops": 2 * size**3 / median / 1e9}


# --- main -----------------------------------------------------------------------------------

def parse_args():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="timed alternations per case")
    parser.add_argument("--size", type=int, nargs=2, metavar=("H", "W"),
                        default=[PAPER_CASE.height, PAPER_CASE.width])
    parser.add_argument("--maxdisp", type=int, default=PAPER_CASE.maxdisp)
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--memory-steps", type=int, default=2,
                        help="steps of each fresh memory process")
    parser.add_argument("--no-memory", action="store_true", help="skip the memory processes")
    parser.add_argument("--no-flops", action="store_true", help="skip the FLOP count")
    parser.add_argument("--activation-checkpointing", action="store_true",
                        help="also ours with runtime.activation_checkpointing on (fp32, and "
                             "bf16 with --bf16), in the same alternation: its time cost "
                             "against the plain step, its memory")
    parser.add_argument("--bf16", action="store_true",
                        help="also ours under bf16 autocast (runtime.precision bf16), in the "
                             "same alternation, against the bf16 matmul peak")
    parser.add_argument("--original-code", type=Path, default=ORIGINAL_CODE)
    parser.add_argument("--device", default=default_device())
    parser.add_argument("--threads", type=int, default=0,
                        help="CPU threads for torch (0: torch's default)")
    parser.add_argument("--keep-freed-memory", action="store_true",
                        help="glibc keeps freed memory in this process (runtime."
                             "keep_freed_memory), for both networks alike; the fresh memory "
                             "processes run without it")
    parser.add_argument("--note", default="",
                        help="recorded with the figures, e.g. what else ran on the machine")
    parser.add_argument("--tiny", action="store_true",
                        help="smoke test: 256x256, maxdisp 48, batch 2, 1 repeat")
    parser.add_argument("--output", type=Path, default=None,
                        help=f"default {DEFAULT_OUTPUT.relative_to(PROJECT)} "
                             "(--tiny: a file in the temp folder)")
    args = parser.parse_args()
    if args.tiny:
        args.size, args.maxdisp = [TINY_CASE.height, TINY_CASE.width], TINY_CASE.maxdisp
        args.batches, args.repeats = [TINY_CASE.batch], 1
    if args.output is None:
        args.output = (Path(tempfile.gettempdir()) / "vs_original_tiny.json" if args.tiny
                       else DEFAULT_OUTPUT)
    return args


def main() -> None:
    args = parse_args()
    device = device_with_threads(args.device, args.threads)
    started = time.perf_counter()
    report = {
        "machine": {**machine_description(device), "load_average_at_start": list(os.getloadavg())},
        "command": command_line(),
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "note": args.note,
        "tiny": args.tiny,
        "original_code": {"path": str(args.original_code), "commit": ORIGINAL_COMMIT},
        "step": "forward (train mode, 3 outputs) + PSMNet smooth-L1 loss (0.5/0.7/1.0, "
                "0 < gt < maxdisp) + backward + Adam (lr 1e-3)",
        "activation_checkpointing": args.activation_checkpointing,
        # process-wide: it acts on the original's steps as on ours
        "keep_freed_memory": keep_freed_memory() if args.keep_freed_memory else False,
        "cases": [],
    }
    print(f"machine: {machine_label(report['machine'])}; "
          f"load average {report['machine']['load_average_at_start']}")

    cases = [VsCase(*args.size, args.maxdisp, batch) for batch in args.batches]
    # memory first, each model in a fresh process, while this one holds nothing big
    memory = {}
    for case in cases:
        print(f"memory, {case.name}:")
        memory[case] = ({} if args.no_memory else
                        memory_of_both(case, args.device, args.original_code, args.threads,
                                       args.memory_steps, bf16=args.bf16,
                                       activation_checkpointing=args.activation_checkpointing))
    if not args.no_flops:
        report["matmul_fp32"] = matmul_gflops(device, size=1024 if args.tiny else 4096)
        print(f"fp32 matmul {report['matmul_fp32']['size']}: "
              f"{report['matmul_fp32']['gflops']:.1f} GFLOP/s")
        if args.bf16:
            report["matmul_bf16"] = matmul_gflops(device, size=1024 if args.tiny else 4096,
                                                  dtype=torch.bfloat16)
            print(f"bf16 matmul: {report['matmul_bf16']['gflops']:.1f} GFLOP/s")
    for case in cases:
        print(f"{case.name}:")
        result = measure_case(case, args.repeats, device, args.original_code,
                              flops=not args.no_flops, bf16=args.bf16,
                              activation_checkpointing=args.activation_checkpointing)
        result["peak_memory"] = memory[case]
        if "flops" in result:
            peaks = {name: report["matmul_bf16" if OUR_VARIANTS.get(name, ("fp32",))[0] == "bf16"
                                  else "matmul_fp32"]["gflops"]
                     for name in result["flops"]}
            result["gflops_per_s"] = {name: result["flops"][name] / result["median_s"][name] / 1e9
                                      for name in result["flops"]}
            # each against its own precision's peak: bf16 against the bf16 matmul's
            result["fraction_of_matmul_peak"] = {name: value / peaks[name] for name, value
                                                 in result["gflops_per_s"].items()}
        report["cases"].append(result)
        medians = result["median_s"]
        print(f"  median: original {medians['original']:.3f} s/step, ours "
              f"{medians['ours']:.3f} s/step, original/ours "
              f"{result['ratio_original_over_ours']:.2f}"
              + (f", ours bf16 {medians[OURS_BF16]:.3f} s/step, original/ours bf16 "
                 f"{result['ratio_original_over'][OURS_BF16]:.2f}" if args.bf16 else "")
              + "; paired ratio " + ", ".join(
                  f"{name} {ratio['geometric_mean']:.2f}"
                  + ("" if ratio["interval_95"] is None else
                     " [{:.2f}, {:.2f}]".format(*ratio["interval_95"]))
                  for name, ratio in result["paired_ratio_original_over"].items())
              + f"; first step: loss difference "
              f"{result['first_step']['loss_difference']:.2e}, final map max difference "
              f"{result['first_step']['final_map_max_abs_difference_px']:.2e} px")
        for name, cost in result["checkpointing_time_cost"].items():
            print(f"  {name}: {cost['geometric_mean']:.2f}x the plain step's time"
                  + ("" if cost["interval_95"] is None else
                     " [{:.2f}, {:.2f}]".format(*cost["interval_95"])))
        if "flops" in result:
            print("  " + ", ".join(
                f"{name} {result['flops'][name] / 1e9:.0f} GFLOP/step, "
                f"{100 * result['fraction_of_matmul_peak'][name]:.1f} % of the matmul peak"
                for name in result["flops"]))
        write_report(args.output, report, quiet=True)
    report["machine"]["load_average_at_end"] = list(os.getloadavg())
    report["total_seconds"] = time.perf_counter() - started
    write_report(args.output, report, quiet=True)
    print(f"wrote {args.output} ({report['total_seconds']:.0f} s)")


if __name__ == "__main__":
    main()
