"""What the paper's network would cost the decisive study: its training step against the study's
model at the study's crop and batch, alternating step by step in one process.

    .venv/bin/python bench/bench_study_model.py [--repeats 5] [--precision bf16]

The study's model, crop and batch are params.yaml's (width 8, one hourglass, maxdisp 128,
64 x 256 crops, batch 4); the paper's network is width 32, 3 hourglasses, maxdisp 192 on the
same crops and batch. Both train from random batches with the L_disp + fg/bg loss under the
given precision (the study ran at bf16: runtime.precision auto on this CPU). Reports each
one's median seconds per step and the ratio; bench/results/study_model.json.
docs/RESULTS.md's cost section reads the ratio from that file.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import torch
from bench_training_step import default_case, make_step
from common import (
    PROJECT,
    StepCase,
    build_model,
    machine_description,
    random_batch,
    read_params,
    write_report,
)

OUTPUT = PROJECT / "bench" / "results" / "study_model.json"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="timed steps of each, after one warm-up")
    parser.add_argument("--precision", choices=["fp32", "bf16"], default="bf16")
    parser.add_argument("--output", default=str(OUTPUT))
    args = parser.parse_args()
    args.params = read_params()

    study = replace(default_case(args), name="study model", precision=args.precision)
    paper = StepCase(name="paper network", width=32, num_hourglasses=3, maxdisp=192,
                     crop=study.crop, batch=study.batch, loss_variant=study.loss_variant,
                     precision=args.precision)
    device = torch.device("cpu")
    steps = {}
    for case in (study, paper):
        model = build_model(case, device)
        step, batch = make_step(model, case, device), random_batch(case, device)
        step(batch)  # warm-up
        steps[case.name] = (step, batch)
    times = {name: [] for name in steps}
    for _ in range(args.repeats):
        for name, (step, batch) in steps.items():  # alternating: noise hits both alike
            start = time.perf_counter()
            step(batch)
            times[name].append(time.perf_counter() - start)
    medians = {name: statistics.median(values) for name, values in times.items()}
    ratio = medians[paper.name] / medians[study.name]
    for name, median in medians.items():
        print(f"{name}: {median:.3f} s per step (median of {args.repeats})")
    print(f"paper network / study model: {ratio:.1f}x")
    write_report(Path(args.output), {
        "machine": machine_description("cpu"), "precision": args.precision,
        "repeats": args.repeats, "cases": [asdict(study), asdict(paper)],
        "seconds": times, "median_s": medians, "ratio": ratio})
    return 0


if __name__ == "__main__":
    sys.exit(main())
