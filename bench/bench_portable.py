"""Benchmark: what the portable mode's pins cost, and which kernels run under them.

    .venv/bin/python bench/bench_portable.py [--rounds 5] [--steps 3] [--output FILE.json]
    .venv/bin/python bench/bench_portable.py --kernels   # the libraries' verbose logs, summarised

Cost: the default training step (params.yaml's network, crop and batch, its loss) and a step of
the default detector's training (its arch at the synthetic images' size, batch_size images with
two vehicles each), each timed in fresh processes with and without the pins
(pipeline.portable.PORTABLE_PINS): the libraries read them when they load, so the two sides
cannot share a process. The sides alternate, the order flipping every round; each process
times `--steps` steps after one warm-up and reports their median. The figure is the paired
ratio pinned / unpinned over the rounds (geometric mean, 95 % interval).

Kernels (`--kernels`): one pinned default step and one detector step with ONEDNN_VERBOSE=1 and
MKL_VERBOSE=1: oneDNN's primitives by implementation, MKL's calls by function and the
conditional-reproducibility branch they ran (CNR), and ATen's capability.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

from bench_common import (
    PROJECT,
    build_model,
    default_case,
    machine_description,
    machine_label,
    make_training_step,
    paired_ratio_of,
    random_batch,
    read_params,
    write_report,
)

from pipeline.machine import kind_name
from pipeline.portable import PORTABLE_PINS, pinned_environment

RESULTS = PROJECT / "bench" / "results"  # portable_<kind>.json: one file per CPU kind
CASES = ("step", "detector")


# --- one case, in the child process -----------------------------------------------------------

def detector_step_function():
    """A training step of params.yaml's detector on random images with two boxes each."""
    import torch

    from pipeline.masks.detector import build_detector
    from pipeline.masks.label_spaces import NUM_CLASSES

    params = read_params()
    synth, detector = params["synth"], params["detector"]
    height, width = synth["height"], synth["width"]
    torch.manual_seed(0)
    model = build_detector(detector["arch"], NUM_CLASSES["vehicles"], weights=None,
                           min_size=height, max_size=width).train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=detector["lr"])
    images, targets = [], []
    for index in range(detector["batch_size"]):
        images.append(torch.rand(3, height, width))
        boxes = torch.tensor([[20.0 + index, 40, 90, 100], [200, 50, 300, 110]])
        masks = torch.zeros(2, height, width, dtype=torch.uint8)
        for mask, (x0, y0, x1, y1) in zip(masks, boxes.int().tolist()):
            mask[y0:y1, x0:x1] = 1
        targets.append({"boxes": boxes, "labels": torch.tensor([1, 2]), "masks": masks})

    def step():
        optimizer.zero_grad(set_to_none=True)
        loss = sum(model(images, targets).values())
        loss.backward()
        optimizer.step()

    return step


def training_step_function():
    import torch

    case = default_case(read_params())
    device = torch.device("cpu")
    step = make_training_step(build_model(case, device), case, device)
    batch = random_batch(case, device)
    return lambda: step(batch)


def child(case: str, steps: int) -> None:
    import torch

    step = detector_step_function() if case == "detector" else training_step_function()
    step()  # warm-up: first-call allocations and oneDNN's kernel generation
    seconds = []
    for _ in range(steps):
        start = time.perf_counter()
        step()
        seconds.append(time.perf_counter() - start)
    print(json.dumps({"median_s": statistics.median(seconds),
                      "capability": torch.backends.cpu.get_cpu_capability(),
                      "threads": torch.get_num_threads()}))


def run_child(case: str, steps: int, env: dict) -> dict:
    done = subprocess.run([sys.executable, __file__, "--child", case, "--steps", str(steps)],
                          capture_output=True, text=True, env=env, check=False)
    if done.returncode != 0:
        raise SystemExit(f"bench_portable: the {case} process failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1]), done.stdout + done.stderr


def unpinned_environment() -> dict:
    env = {name: value for name, value in os.environ.items() if name not in PORTABLE_PINS}
    env.setdefault("OMP_NUM_THREADS", pinned_environment()["OMP_NUM_THREADS"])  # the same threads
    return env


# --- the two reports --------------------------------------------------------------------------

def cost(rounds: int, steps: int) -> dict:
    sides = {"pinned": pinned_environment(unpinned_environment()), "unpinned": unpinned_environment()}
    result = {}
    for case in CASES:
        seconds = {side: [] for side in sides}
        for repeat in range(rounds):
            for side in (list(sides) if repeat % 2 == 0 else list(reversed(sides))):
                measured, _ = run_child(case, steps, sides[side])
                seconds[side].append(measured["median_s"])
        result[case] = {"median_s": {side: statistics.median(values)
                                     for side, values in seconds.items()},
                        "all_s": seconds,
                        "pinned_over_unpinned": paired_ratio_of(seconds["pinned"],
                                                                seconds["unpinned"])}
        ratio = result[case]["pinned_over_unpinned"]
        print(f"{case}: pinned {result[case]['median_s']['pinned']:.3f} s, unpinned "
              f"{result[case]['median_s']['unpinned']:.3f} s, ratio "
              f"{ratio['geometric_mean']:.3f} {ratio['interval_95']}", flush=True)
    return result


def kernels() -> dict:
    env = dict(pinned_environment(unpinned_environment()), ONEDNN_VERBOSE="1", MKL_VERBOSE="1")
    summary = {}
    for case in CASES:
        measured, log = run_child(case, 1, env)
        onednn = Counter(",".join(line.split(",")[4:6]) for line in log.splitlines()
                         if line.startswith("onednn_verbose,v1,primitive,exec,cpu"))
        mkl = Counter(re.sub(r"\(.*?CNR:(\S+).*", r" CNR:\1", line.removeprefix("MKL_VERBOSE "))
                      for line in log.splitlines()
                      if line.startswith("MKL_VERBOSE") and "CNR:" in line)
        isa = [line.split("isa:")[1] for line in log.splitlines() if ",isa:" in line][:1]
        summary[case] = {"aten_capability": measured["capability"], "onednn_isa": isa,
                         "onednn_primitives": dict(onednn.most_common()),
                         "mkl_calls": dict(mkl.most_common())}
        print(json.dumps({case: summary[case]}, indent=2))
    return summary


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--kernels", action="store_true", help="summarise the verbose logs only")
    parser.add_argument("--output", type=Path,
                        help="default: bench/results/portable_<this CPU kind>.json")
    parser.add_argument("--child", choices=CASES, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.child, args.steps)
        return 0
    machine = machine_description()  # this process: unpinned; "pins" says what the other side had
    output = args.output or RESULTS / f"portable_{kind_name(machine)}.json"
    print(f"machine: {machine_label(machine)}")
    if args.kernels:
        report = {"machine": machine, "kernels": kernels()}
        write_report(output.with_name(output.stem + "_kernels.json"), report)
        return 0
    report = {"machine": machine, "rounds": args.rounds, "steps_per_process": args.steps,
              "pins": PORTABLE_PINS, "cost": cost(args.rounds, args.steps)}
    write_report(output, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
