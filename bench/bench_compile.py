"""Benchmark: our training step in eager PyTorch against the same model under torch.compile.

bench/README section 15 finds the convolutions (oneDNN) at 65 % of our fp32 step; the rest
(batch norm, ReLU, the soft-argmax, the upsampling, copies) is memory traffic that eager
PyTorch runs one operator at a time. torch.compile's inductor backend fuses such operators into
generated C++ loops (it needs a C++ compiler on the machine) and leaves the convolutions to
oneDNN: this script measures what that buys, before anyone builds a runtime option on it.

Three contenders, one process, the same weights (the original's random weights, loaded
strictly into ours, as bench_vs_original.py) and inputs, each with its own Adam: the original
PSMNet code (imported from ../shared/anchors/psmnet-official), ours eager, ours under
torch.compile. One first step each (the compiled one's includes the compilation: compile_s;
their losses and maps say what fusion changes by rounding), then `--repeats` alternations of
the three, the order flipping every repeat; medians of each. The figures: original / compiled
(issue 14's target is >= 2.0x in fp32) and eager / compiled.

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
    ORIGINAL_CODE,
    PAPER_CASE,
    TINY_CASE,
    VsCase,
    build_pair,
    command_line,
    make_step,
    random_inputs,
)
from common import PROJECT, machine_description, write_report


def measure(case: VsCase, precision: str, repeats: int, code_dir: Path) -> dict:
    cpu = torch.device("cpu")
    original, eager, load_report = build_pair(case, cpu, code_dir)
    compiled_model = copy.deepcopy(eager)  # before any step: all three hold the same weights
    steps = {"original": make_step(original, case.maxdisp),
             "eager": make_step(eager, case.maxdisp, precision),
             # the compiled module shares its parameters with compiled_model: make_step's Adam
             # updates the same tensors the compiled graph reads
             "compiled": make_step(torch.compile(compiled_model), case.maxdisp, precision)}
    inputs = random_inputs(case, cpu)

    first, compile_s = {}, None
    for name, step in steps.items():
        start = time.perf_counter()
        first[name] = step(inputs)
        if name == "compiled":
            compile_s = time.perf_counter() - start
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
        "weights": load_report,
        # the first step's loss and map from identical weights: what fusion changes by rounding
        "first_loss": {name: loss for name, (loss, _) in first.items()},
        "first_map_max_abs_px": {
            "eager_vs_compiled": float((first["eager"][1] - first["compiled"][1]).abs().max()),
            "original_vs_eager": float((first["original"][1] - first["eager"][1]).abs().max()),
        },
        "median_s": medians, "all_s": seconds,
        "original_over_eager": medians["original"] / medians["eager"],
        "original_over_compiled": medians["original"] / medians["compiled"],
        "eager_over_compiled": medians["eager"] / medians["compiled"],
    }


def parse_args():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--precision", nargs="+", choices=("fp32", "bf16"), default=["fp32"])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--original-code", type=Path, default=ORIGINAL_CODE,
                        help="folder holding the original's models/stackhourglass.py")
    parser.add_argument("--tiny", action="store_true",
                        help="smoke test at 256x256 / maxdisp 48, written to the temp folder")
    return parser.parse_args()


def main() -> None:
    args = parse_args()
    case = TINY_CASE if args.tiny else PAPER_CASE
    results_dir = Path(tempfile.gettempdir()) if args.tiny else PROJECT / "bench" / "results"
    report = {"machine": machine_description(), "command": command_line(), "results": []}
    for precision in args.precision:
        result = measure(case, precision, 1 if args.tiny else args.repeats, args.original_code)
        report["results"].append(result)
        median = result["median_s"]
        print(f"{case.name}, {precision}: original {median['original']:.2f} s, ours eager "
              f"{median['eager']:.2f} s, ours compiled {median['compiled']:.2f} s per step; "
              f"original / compiled {result['original_over_compiled']:.2f}x, eager / compiled "
              f"{result['eager_over_compiled']:.2f}x (compiling took {result['compile_s']:.0f} s)")
    write_report(results_dir / "compile.json", report)


if __name__ == "__main__":
    main()
