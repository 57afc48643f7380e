"""Benchmark: our training step in eager PyTorch against the same model under torch.compile.

bench/README section 15 finds the convolutions (oneDNN) at 65 % of our fp32 step; the rest
(batch norm, ReLU, the soft-argmax, the upsampling, copies) is memory traffic that eager
PyTorch runs one operator at a time. torch.compile's inductor backend fuses such operators into
generated C++ loops (it needs a C++ compiler on the machine) and leaves the convolutions to
oneDNN: this script measures what that buys, before anyone builds a runtime option on it.

Both models hold the same weights; each has its own Adam. The compiled one's first step
includes the compilation (recorded as compile_s). Then `--repeats` alternations, the order
flipping every repeat, medians of each: the figure is the ratio eager / compiled.

    .venv/bin/python bench/bench_compile.py [--precision fp32 bf16] [--repeats 3]
    .venv/bin/python bench/bench_compile.py --tiny     # smoke test, 256x256 / maxdisp 48

Results: bench/results/compile.json (the machine, the command, every step time).
"""

from __future__ import annotations

import argparse
import copy
import statistics
import tempfile
import time
from pathlib import Path

import torch
from bench_vs_original import (
    PAPER_CASE,
    TINY_CASE,
    VsCase,
    build_ours,
    command_line,
    make_step,
    random_inputs,
)
from common import PROJECT, machine_description, write_report


def measure(case: VsCase, precision: str, repeats: int) -> dict:
    torch.manual_seed(0)
    eager = build_ours(case.maxdisp).train()
    compiled_model = copy.deepcopy(eager)
    steps = {"eager": make_step(eager, case.maxdisp, precision),
             # the compiled module shares its parameters with compiled_model: make_step's Adam
             # updates the same tensors the compiled graph reads
             "compiled": make_step(torch.compile(compiled_model), case.maxdisp, precision)}
    inputs = random_inputs(case, torch.device("cpu"))

    start = time.perf_counter()
    compiled_loss, compiled_map = steps["compiled"](inputs)
    compile_s = time.perf_counter() - start
    eager_loss, eager_map = steps["eager"](inputs)
    seconds = {name: [] for name in steps}
    for repeat in range(repeats):
        order = list(steps) if repeat % 2 == 0 else list(reversed(steps))
        for name in order:
            start = time.perf_counter()
            steps[name](inputs)
            seconds[name].append(time.perf_counter() - start)
    medians = {name: statistics.median(values) for name, values in seconds.items()}
    return {
        "case": case.name, "precision": precision, "compile_s": compile_s,
        # the first step's loss and map from identical weights: what fusion changes by rounding
        "first_loss": {"eager": eager_loss, "compiled": compiled_loss},
        "first_map_max_abs_px": float((eager_map - compiled_map).abs().max()),
        "median_s": medians, "all_s": seconds,
        "eager_over_compiled": medians["eager"] / medians["compiled"],
    }


def parse_args():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--precision", nargs="+", choices=("fp32", "bf16"), default=["fp32"])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--tiny", action="store_true",
                        help="smoke test at 256x256 / maxdisp 48, written to the temp folder")
    return parser.parse_args()


def main() -> None:
    args = parse_args()
    case = TINY_CASE if args.tiny else PAPER_CASE
    results_dir = Path(tempfile.gettempdir()) if args.tiny else PROJECT / "bench" / "results"
    report = {"machine": machine_description(), "command": command_line(), "results": []}
    for precision in args.precision:
        result = measure(case, precision, 1 if args.tiny else args.repeats)
        report["results"].append(result)
        print(f"{case.name}, {precision}: eager {result['median_s']['eager']:.2f} s, compiled "
              f"{result['median_s']['compiled']:.2f} s per step "
              f"({result['eager_over_compiled']:.2f}x; compiling took {result['compile_s']:.0f} s)")
    write_report(results_dir / "compile.json", report)


if __name__ == "__main__":
    main()
