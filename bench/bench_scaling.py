"""Benchmark: how the paper network's training step grows with the crop and with maxdisp.

Issue 14, item 4. Our PSMNet at the paper's size (width 32, 3 hourglasses), one training step
as bench_vs_original.py takes it (forward in train mode, PSMNet's smooth-L1 loss over the three
outputs, backward, an Adam step; random images and disparities), at batch 1:

- crop area at maxdisp 192: 256x512 (the paper's crop), 320x640, 256x1024, 320x1024, 384x1248
  (KITTI's full size, padded to 16);
- maxdisp at 256x512: 96, 192, 288.

Nothing smaller than 256x512 runs at batch 1: the feature network's coarsest pyramid branch
pools the 1/4-size features in 64x64 windows (clamped to the input), and BatchNorm in training
mode needs at least two pooled values per channel, which 256x512 gives (1x2). Smaller crops
train at batch 2 and up.

Time: every case in ONE process, alternating (bench_common.alternate: one warm-up step each, then
`--repeats` rounds, the order flipping every round), so that the machine's noise, which moves
a figure taken minutes apart by tens of percent here, slows all cases alike; the median of each
is reported. One model per maxdisp (the same seed) serves every crop of it. Peak memory: each
case in a fresh process (its own VmHWM on the CPU) that builds the model and takes two steps. The cost volume and the 3D aggregation
are linear in H x W x D by construction and the 2D feature network in H x W, so the model to
test is cost = a * (H x W) + b * (H x W x D): a least-squares fit of it over every case gives
each case's ratio measured / model (1.0 = the model holds), for time and for peak memory, and
the share of the paper case's cost that grows with D.

    .venv/bin/python bench/bench_scaling.py [--repeats 5]        # ~18 min on 2 cores
    .venv/bin/python bench/bench_scaling.py --tiny                # smoke test, about a minute

Results: bench/results/scaling.json and bench/results/scaling.png (time and peak memory
against the work, both sweeps).
"""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

import torch
from bench_common import (
    PROJECT,
    VsCase,
    alternate,
    build_ours,
    machine_description,
    machine_label,
    make_psmnet_step,
    random_inputs,
    run_in_fresh_process,
    vm_hwm_mb,
    write_report,
)

DEFAULT_OUTPUT = PROJECT / "bench" / "results" / "scaling.json"
AREA_SWEEP = ((256, 512), (320, 640), (256, 1024), (320, 1024), (384, 1248))  # at maxdisp 192
MAXDISP_SWEEP = (96, 192, 288)                                             # at 256 x 512
PAPER_CROP, PAPER_MAXDISP = (256, 512), 192
TINY_AREAS, TINY_MAXDISPS = ((256, 512), (256, 576)), (16, 32)


def cases(tiny: bool) -> list[tuple[str, VsCase]]:
    """(sweep, case) in the order they run; the paper's case belongs to both sweeps, run once."""
    areas, maxdisps = (TINY_AREAS, TINY_MAXDISPS) if tiny else (AREA_SWEEP, MAXDISP_SWEEP)
    crop_for_maxdisp = areas[-1] if tiny else PAPER_CROP
    maxdisp_for_area = maxdisps[-1] if tiny else PAPER_MAXDISP
    chosen = [("area", VsCase(h, w, maxdisp_for_area, 1)) for h, w in areas]
    chosen += [("maxdisp", VsCase(*crop_for_maxdisp, maxdisp, 1)) for maxdisp in maxdisps
               if maxdisp != maxdisp_for_area]
    return chosen


MEMORY_STEPS = 2  # steps of each fresh memory process: Adam's state exists from the first


def case_name(case: VsCase) -> str:
    return f"{case.height}x{case.width} D{case.maxdisp}"


def peak_memory(case: VsCase, threads: int) -> dict:
    """One case alone in this (fresh) process: its peak memory after MEMORY_STEPS steps."""
    if threads > 0:
        torch.set_num_threads(threads)
    baseline = vm_hwm_mb()
    torch.manual_seed(0)
    step = make_psmnet_step(build_ours(case.maxdisp).train(), case.maxdisp)
    inputs = random_inputs(case, torch.device("cpu"))
    for _ in range(MEMORY_STEPS):
        step(inputs)
    return {"peak_memory_mb": vm_hwm_mb(), "baseline_mb": baseline}


def alternating_step_times(chosen: list[VsCase], repeats: int) -> dict:
    """Every case's training step in this process, alternating (bench_common.alternate)."""
    steps = {}
    for maxdisp in sorted({case.maxdisp for case in chosen}):
        torch.manual_seed(0)
        steps[maxdisp] = make_psmnet_step(build_ours(maxdisp).train(), maxdisp)
    functions = {}
    for case in chosen:
        inputs = random_inputs(case, torch.device("cpu"))
        functions[case_name(case)] = (lambda step=steps[case.maxdisp], inputs=inputs:
                                      step(inputs))
    return alternate(functions, repeats, lambda _: contextlib.nullcontext())


def work(case: VsCase) -> int:
    """Pixels x disparity levels: what the cost volume and the 3D convolutions scale with."""
    return case.height * case.width * case.maxdisp * case.batch


def fit_pixels_and_work(rows: list[dict], key: str) -> dict:
    """Least squares of value = a * pixels + b * work over the rows; adds `<key>_over_model`
    (measured / fitted) to each row and returns a, b."""
    import numpy as np

    design = np.array([[row["height"] * row["width"], row["work"]] for row in rows], dtype=float)
    values = np.array([row[key] for row in rows], dtype=float)
    (per_pixel, per_work), *_ = np.linalg.lstsq(design, values, rcond=None)
    for row, fitted in zip(rows, design @ np.array([per_pixel, per_work])):
        row[f"{key}_over_model"] = float(row[key] / fitted)
    return {"per_pixel": float(per_pixel), "per_pixel_and_disparity": float(per_work)}


def plot(rows: list[dict], path: Path, label: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(10, 4))
    for sweep, marker in (("area", "o"), ("maxdisp", "s")):
        chosen = [row for row in rows if sweep in row["sweeps"]]
        work_g = [row["work"] / 1e6 for row in chosen]
        axes[0].plot(work_g, [row["median_s"] for row in chosen], marker, label=f"{sweep} sweep")
        axes[1].plot(work_g, [row["peak_memory_mb"] / 1024 for row in chosen], marker,
                     label=f"{sweep} sweep")
        for row, x in zip(chosen, work_g):
            axes[0].annotate(row["name"], (x, row["median_s"]), fontsize=7,
                             textcoords="offset points", xytext=(4, -8))
    for axis, ylabel in zip(axes, ("seconds per training step", "peak memory (GiB)")):
        axis.set_xlabel("work: H x W x maxdisp (millions)")
        axis.set_ylabel(ylabel)
        axis.set_xlim(left=0)
        axis.set_ylim(bottom=0)
        axis.grid(alpha=0.3)
        axis.legend()
    figure.suptitle(f"PSMNet (width 32, 3 hourglasses) training step, batch 1: {label}",
                    fontsize=9)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--tiny", action="store_true", help="small sizes, a smoke test")
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT)
    args = parser.parse_args()

    machine = machine_description(torch.device("cpu"))
    print(f"machine: {machine_label(machine)}")
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    rows: dict[str, dict] = {}
    timed_cases: list[VsCase] = []
    for sweep, case in cases(args.tiny):
        name = case_name(case)
        if name in rows:
            rows[name]["sweeps"].append(sweep)
            continue
        timed_cases.append(case)
        # memory first, each case in a fresh process, while this one holds nothing big
        result = run_in_fresh_process(peak_memory, case, args.threads)
        if "error" in result:
            raise SystemExit(f"{name}: {result['error']}")
        rows[name] = {"name": name, "sweeps": [sweep], "height": case.height,
                      "width": case.width, "maxdisp": case.maxdisp, "work": work(case), **result}
        print(f"{name}: peak {result['peak_memory_mb']:.0f} MB")
    timing = alternating_step_times(timed_cases, args.repeats)
    for name, seconds in timing["all_s"].items():
        rows[name].update(all_s=seconds, median_s=timing["median_s"][name],
                          threads=torch.get_num_threads())
        print(f"{name}: {rows[name]['median_s']:.2f} s per step "
              f"({min(seconds):.2f}-{max(seconds):.2f})")
    # the paper's case sits in both sweeps
    paper = rows.get(f"{PAPER_CROP[0]}x{PAPER_CROP[1]} D{PAPER_MAXDISP}")
    if paper is not None and "maxdisp" not in paper["sweeps"]:
        paper["sweeps"].append("maxdisp")
    table = list(rows.values())
    fits = {key: fit_pixels_and_work(table, key) for key in ("median_s", "peak_memory_mb")}
    print(f"{'case':>18} {'s/step':>8} {'x model':>8} {'peak MB':>9} {'x model':>8}")
    for row in table:
        print(f"{row['name']:>18} {row['median_s']:8.2f} {row['median_s_over_model']:8.2f} "
              f"{row['peak_memory_mb']:9.0f} {row['peak_memory_mb_over_model']:8.2f}")
    if paper is not None:
        for key, fit in fits.items():
            grows = fit["per_pixel_and_disparity"] * paper["work"]
            fit["paper_case_share_growing_with_maxdisp"] = grows / paper[key]
            print(f"{key}: {100 * grows / paper[key]:.0f} % of the paper case's grows with maxdisp")

    command = "python bench/bench_scaling.py" + (" --tiny" if args.tiny else "") + \
        f" --repeats {args.repeats}"
    write_report(args.output, {"machine": machine, "command": command, "batch": 1,
                               "model": {"width": 32, "num_hourglasses": 3},
                               "fits": fits, "rows": table}, quiet=True)
    plot(table, args.output.with_suffix(".png"), machine_label(machine))
    print(f"wrote {args.output} and {args.output.with_suffix('.png')}")


if __name__ == "__main__":
    main()
