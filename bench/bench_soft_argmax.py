"""Benchmark: the banded soft-argmax of training against the whole-volume one it replaced.

In training, PSMNet._cost_to_disparity now upsamples the cost along disparity, soft-maxes it
and takes the expectation a band of rows at a time, and recomputes the bands in the backward
(pipeline/models/soft_argmax.py) instead of keeping three full-resolution volumes per head.
This script times both in one process: "banded" is the code as it is; "whole" is the same
network with the earlier _cost_to_disparity (the whole volume upsampled, F.softmax,
disparity_regression; `whole_volume_cost_to_disparity` below) put in while it runs.

Cases, two copies of one model alternating (the order flips every repeat), one warm-up each,
medians of `--repeats`:
- one head's cost -> disparity alone (forward + backward) at the paper's size, batch 1;
- training steps (forward, the project's loss `disp+fgbg`, backward, Adam; random batch) of the
  paper network (width 32, 3 hourglasses, maxdisp 192, 256x512) at batch 1 in fp32 and bf16 and
  at batch 2 in fp32, and of the default network (params.yaml's model, crop and batch) in fp32;
- the peak memory (RSS) of each contender's paper step at batch 1, fp32, each in a fresh
  process (model, batch and two steps).
The first step's loss of both is kept: the two compute the same function up to rounding.

    .venv/bin/python bench/bench_soft_argmax.py [--repeats 3]   # about 5 min on 2 cores
    .venv/bin/python bench/bench_soft_argmax.py --tiny          # smoke test (seconds)

Results: bench/results/soft_argmax.json (the machine, the command, every time).
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile
from dataclasses import asdict, replace
from pathlib import Path

import torch
import torch.nn.functional as F
from bench_training_step import alternating_steps, default_case, make_step, paper_case
from bench_vs_original import command_line, vm_hwm_mb
from common import (
    PROJECT,
    StepCase,
    alternate,
    build_model,
    machine_description,
    random_batch,
    read_params,
    run_in_fresh_process,
    write_report,
)

from pipeline.models import PSMNet, disparity_regression
from pipeline.models.upsampling import upsample_trilinear

CONTENDERS = ("banded", "whole")


def whole_volume_cost_to_disparity(self, cost, height, width):
    """PSMNet._cost_to_disparity as it was before the banded soft-argmax (commit b29cead)."""
    cost = upsample_trilinear(cost, (self.maxdisp, height, width), self.align_corners)
    logits = cost.squeeze(1)
    if self.negate_cost:
        logits = -logits
    return disparity_regression(F.softmax(logits, dim=1))


@contextlib.contextmanager
def soft_argmax(contender: str):
    """The network's soft-argmax as it is ("banded") or as it was ("whole")."""
    banded = PSMNet._cost_to_disparity
    if contender == "whole":
        PSMNet._cost_to_disparity = whole_volume_cost_to_disparity
    try:
        yield
    finally:
        PSMNet._cost_to_disparity = banded


def with_ratio(result: dict) -> dict:
    result["whole_over_banded"] = result["median_s"]["whole"] / result["median_s"]["banded"]
    return result


def head_case(case: StepCase, repeats: int) -> dict:
    """One head's cost (B, 1, D/4, H/4, W/4) -> disparity, forward + backward."""
    torch.manual_seed(0)
    model = PSMNet(maxdisp=case.maxdisp, width=case.width, num_hourglasses=1).train()
    height, width = case.crop
    cost = torch.randn(case.batch, 1, case.maxdisp // 4, height // 4, width // 4,
                       requires_grad=True)
    weights = torch.randn(case.batch, height, width)

    def forward_backward() -> float:
        disparity = model._cost_to_disparity(cost, height, width)
        gradient, = torch.autograd.grad((disparity * weights).sum(), cost)
        return float(gradient.abs().sum())

    result = with_ratio(alternate(dict.fromkeys(CONTENDERS, forward_backward), repeats,
                                  soft_argmax))
    return {"kind": "one head's cost to disparity, forward + backward", **asdict(case), **result}


def training_case(case: StepCase, repeats: int) -> dict:
    result = with_ratio(alternating_steps(case, CONTENDERS, soft_argmax, repeats))
    return {"kind": "training step", **asdict(case), **result}


def step_memory(case: StepCase, contender: str) -> dict:
    """Peak RSS (MB, VmHWM) of building the model and running two steps, and the RSS after
    the imports (run in a fresh process)."""
    device = torch.device("cpu")
    baseline = vm_hwm_mb()
    with soft_argmax(contender):
        model = build_model(case, device)
        step = make_step(model, case, device)
        batch = random_batch(case, device)
        for _ in range(2):
            step(batch)
    return {"contender": contender, "peak_rss_mb": vm_hwm_mb(), "baseline_mb": baseline}


def cases(tiny: bool) -> tuple[StepCase, list[StepCase]]:
    """The head's case and the training steps' cases."""
    # bench_training_step's case builders read these two attributes
    settings = argparse.Namespace(params=read_params(), paper_crop=[256, 512])
    default = replace(default_case(settings), name="default fp32")
    paper = paper_case(settings, batch=1, loss_variant=default.loss_variant)
    if tiny:  # the paper's crop (the smallest its pyramid pooling takes), a small network
        paper = replace(paper, name="paper crop b1, width 8, maxdisp 48", width=8, maxdisp=48)
        return paper, [replace(paper, name=paper.name + " fp32")]
    steps = [replace(paper, name="paper b1 fp32"),
             replace(paper, name="paper b1 bf16", precision="bf16"),
             replace(paper, name="paper b2 fp32", batch=2),
             default]
    return paper, steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--tiny", action="store_true",
                        help="smoke test: a small network at batch 1, written to the temp folder")
    args = parser.parse_args()
    repeats = 1 if args.tiny else args.repeats
    head, steps = cases(args.tiny)
    results = [head_case(head, repeats)]
    results += [training_case(case, repeats) for case in steps]
    memory = [run_in_fresh_process(step_memory, steps[0], contender) for contender in CONTENDERS]
    for result in results:
        median = result["median_s"]
        print(f"{result['kind']}, {result['name']}: banded {median['banded']:.3f} s, whole "
              f"{median['whole']:.3f} s: {result['whole_over_banded']:.2f}x")
    for record in memory:
        print(f"peak RSS, {steps[0].name}: {record}")
    results_dir = Path(tempfile.gettempdir()) if args.tiny else PROJECT / "bench" / "results"
    write_report(results_dir / "soft_argmax.json",
                 {"machine": machine_description(), "command": command_line(),
                  "results": results, "peak_memory": memory})


if __name__ == "__main__":
    main()
