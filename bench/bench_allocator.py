"""Benchmark: what glibc's handling of large allocations costs the paper-config training step.

On Linux, glibc serves allocations above 32 MB (and, after trimming, smaller ones) with fresh
memory maps and gives them back on free, so every step the kernel faults in and zeroes the
pages of each large tensor again. This script measures that cost: the same training step
(the paper network, width 32, 3 hourglasses, maxdisp 192, 256x512, fp32, loss `disp+fgbg`,
Adam; random batch) in fresh processes that differ only in glibc's malloc settings, read from
the environment at process start:

- "glibc default": no setting;
- "no trim": MALLOC_MMAP_THRESHOLD_=32 MB (the most glibc takes), MALLOC_TRIM_THRESHOLD_=16 GB,
  MALLOC_TOP_PAD_=256 MB: allocations up to 32 MB come from the heap, which is never given back;
- "no mmap": MALLOC_MMAP_MAX_=0 and the same trim and pad: every allocation from the heap;
- "THP": PyTorch's THP_MEM_ALLOC_ENABLE=1 (allocations of 2 MB and more on transparent huge
  pages, where the kernel allows them on request);
- "keep_freed_memory": the pipeline's `runtime.keep_freed_memory`, glibc's mallopt called at
  run time by pipeline.host_memory (as "no mmap", trimming off altogether), after the imports.

`--model default` times params.yaml's model and pretraining step (crop, batch, loss) instead.

Each process builds the model, runs one warm-up step and `--steps` timed steps, and reports
their median, its system and user CPU seconds and minor page faults per step (getrusage), and
its peak RSS (VmHWM). The settings alternate process by process, the order flipping every
round, `--rounds` rounds; the medians over rounds are reported.

    .venv/bin/python bench/bench_allocator.py [--rounds 2] [--steps 3]   # about 5 min on 2 cores
    .venv/bin/python bench/bench_allocator.py --tiny                     # smoke test (1 min)
    .venv/bin/python bench/bench_allocator.py --model default --settings "glibc default" keep_freed_memory

Results: bench/results/allocator[_<H>x<W>|_default].json, or `--output` (the machine, the
command, every process's figures).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from bench_common import PROJECT, command_line, machine_description, write_report

GIB = 2**30
SETTINGS = {
    "glibc default": {},
    "no trim": {"MALLOC_MMAP_THRESHOLD_": str(32 * 2**20), "MALLOC_TRIM_THRESHOLD_": str(16 * GIB),
                "MALLOC_TOP_PAD_": str(256 * 2**20)},
    "no mmap": {"MALLOC_MMAP_MAX_": "0", "MALLOC_TRIM_THRESHOLD_": str(16 * GIB),
                "MALLOC_TOP_PAD_": str(256 * 2**20)},
    "THP": {"THP_MEM_ALLOC_ENABLE": "1"},
    # the pipeline's own setting: glibc told at run time, by pipeline.host_memory
    "keep_freed_memory": {},
}
# settings the child applies itself, after its imports, as a stage does
AT_RUN_TIME = ("keep_freed_memory",)
# the environment variables any setting touches: removed from the child's environment first
SETTING_VARIABLES = sorted({name for setting in SETTINGS.values() for name in setting})

# One process's work; prints one JSON line.
CHILD = """
import json, resource, statistics, sys, time
from dataclasses import replace
sys.path.insert(0, {bench!r})
import torch
from bench_common import build_model, default_case, make_training_step, paper_case, random_batch
from bench_common import read_params
from pipeline.host_memory import keep_freed_memory
if {keep_freed!r}:
    assert keep_freed_memory()
if {model!r} == "default":
    case = default_case(read_params())
else:
    case = replace(paper_case({crop!r}, batch={batch}, loss_variant="disp+fgbg"), width={width},
                   maxdisp={maxdisp})
device = torch.device("cpu")
model = build_model(case, device)
step = make_training_step(model, case, device)
batch = random_batch(case, device)
first_loss = step(batch)
before = resource.getrusage(resource.RUSAGE_SELF)
seconds = []
for _ in range({steps}):
    start = time.perf_counter()
    step(batch)
    seconds.append(time.perf_counter() - start)
after = resource.getrusage(resource.RUSAGE_SELF)
status = open("/proc/self/status").read()
peak_kb = int(status.split("VmHWM:")[1].split()[0])
print(json.dumps({{"median_s": statistics.median(seconds), "all_s": seconds,
                  "first_loss": first_loss,
                  "system_s_per_step": (after.ru_stime - before.ru_stime) / {steps},
                  "user_s_per_step": (after.ru_utime - before.ru_utime) / {steps},
                  "minor_faults_per_step": (after.ru_minflt - before.ru_minflt) / {steps},
                  "peak_rss_gb": peak_kb / 2**20}}))
"""


def run_process(setting: str, steps: int, model: str, crop, width: int, maxdisp: int,
                batch: int) -> dict:
    environment = {name: value for name, value in os.environ.items()
                   if name not in SETTING_VARIABLES}
    environment.update(SETTINGS[setting])
    code = CHILD.format(bench=str(PROJECT / "bench"), keep_freed=setting in AT_RUN_TIME,
                        model=model, crop=list(crop), width=width, maxdisp=maxdisp, steps=steps,
                        batch=batch)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=environment, cwd=PROJECT, check=False)
    if done.returncode != 0:
        return {"error": done.stderr[-2000:]}
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--tiny", action="store_true",
                        help="smoke test: a small network at the paper's crop, 1 round of 1 "
                             "step, written to the temp folder")
    parser.add_argument("--crop", type=int, nargs=2, metavar=("H", "W"), default=[256, 512],
                        help="the paper network's crop (another than 256x512 is written to "
                             "allocator_<H>x<W>.json)")
    parser.add_argument("--settings", nargs="+", choices=list(SETTINGS), default=list(SETTINGS),
                        metavar="SETTING", help=f"of {list(SETTINGS)}")
    parser.add_argument("--model", choices=("paper", "default"), default="paper",
                        help="default: params.yaml's model and pretraining step (crop, batch, "
                             "loss) instead of the paper network, written to "
                             "allocator_default.json")
    parser.add_argument("--output", type=Path, help="the JSON file (default: by case, above)")
    args = parser.parse_args()
    rounds, steps = (1, 1) if args.tiny else (args.rounds, args.steps)
    # the tiny case at batch 2: at 256x256 and batch 1 the SPP's BatchNorm sees one value
    crop, width, maxdisp, batch = (((256, 256), 8, 48, 2) if args.tiny else
                                   (tuple(args.crop), 32, 192, 1))
    suffix = "" if args.tiny or crop == (256, 512) else f"_{crop[0]}x{crop[1]}"
    if args.model == "default" and not args.tiny:
        suffix = "_default"

    processes = {setting: [] for setting in args.settings}
    for round_index in range(rounds):
        order = list(processes) if round_index % 2 == 0 else list(reversed(processes))
        for setting in order:
            result = run_process(setting, steps, "paper" if args.tiny else args.model, crop,
                                 width, maxdisp, batch)
            processes[setting].append(result)
            shown = ("error" if "error" in result else
                     f"{result['median_s']:.3f} s/step, system {result['system_s_per_step']:.3f}"
                     f" s, {result['minor_faults_per_step']:.0f} faults/step, peak "
                     f"{result['peak_rss_gb']:.2f} GB")
            print(f"round {round_index + 1}, {setting}: {shown}", flush=True)

    summary = {}
    for setting, results in processes.items():
        good = [result for result in results if "error" not in result]
        if good:
            summary[setting] = {key: statistics.median(result[key] for result in good)
                                for key in ("median_s", "system_s_per_step", "user_s_per_step",
                                            "minor_faults_per_step", "peak_rss_gb")}
    default = summary.get("glibc default")
    for setting, figures in summary.items():
        ratio = "" if default is None else f", default / this {default['median_s'] / figures['median_s']:.2f}x"
        print(f"{setting}: {figures['median_s']:.3f} s/step{ratio}, system "
              f"{figures['system_s_per_step']:.3f} s/step, "
              f"{figures['minor_faults_per_step']:.0f} faults/step, peak {figures['peak_rss_gb']:.2f} GB")
    results_dir = Path(tempfile.gettempdir()) if args.tiny else PROJECT / "bench" / "results"
    output = args.output if args.output and not args.tiny else results_dir / f"allocator{suffix}.json"
    case = ({"model": "params.yaml's, its pretraining step"} if args.model == "default" and
            not args.tiny else {"crop": list(crop), "width": width, "maxdisp": maxdisp,
                                "batch": batch})
    write_report(output,
                 {"machine": machine_description(), "command": command_line(),
                  "case": {**case, "precision": "fp32", "steps": steps, "rounds": rounds},
                  "settings": SETTINGS, "processes": processes, "summary": summary})


if __name__ == "__main__":
    main()
