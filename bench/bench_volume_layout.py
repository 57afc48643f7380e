"""Benchmark: the cost volume kept channels-last through the network, against the earlier code.

pipeline/models/volume_layout.py makes every 3D convolution of the aggregation return a
channels-last volume on the CPU. Before it, only the concatenation volume was made
channels-last, and at batch 1 the first convolution PyTorch ran with its own kernel (small
volumes) returned the default layout, which every later convolution then ran on. This script
times both in one process: "kept" is the code as it is; "earlier" is the same code with the
convolutions' conversion switched off (volume_layout.channels_last_on_cpu replaced by the
identity while it runs; psmnet.py's conversion of the concatenation volume stays, as before).

Cases, each two copies of one model alternating (the order flips every repeat), one warm-up
each, medians of `--repeats`:
- training steps (forward, the project's loss `disp+fgbg`, backward, Adam; random batch) of the
  paper network (width 32, 3 hourglasses, maxdisp 192, 256x512, batch 1) in fp32 and bf16, and
  of the default one (params.yaml's model and pretraining crop and batch) in fp32 and bf16;
- inference of one 375x1242 pair (`predict_disparity`, eval mode) of the paper network and the
  default one (its trained weights when models/finetune/model.pt exists), fp32.
The first step's loss (training) or map (inference) of both is kept: the layout changes values
only by rounding.

    .venv/bin/python bench/bench_volume_layout.py [--repeats 3]   # about 5 min on 2 cores
    .venv/bin/python bench/bench_volume_layout.py --tiny          # smoke test (seconds)

Results: bench/results/volume_layout.json (the machine, the command, every time).
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile
from dataclasses import asdict, replace
from pathlib import Path

from bench_inference import alternating_inference, kitti_size_pair, networks
from bench_training_step import alternating_steps, default_case, paper_case
from bench_vs_original import command_line
from common import (
    PROJECT,
    StepCase,
    machine_description,
    read_params,
    write_report,
)

from pipeline.models import volume_layout

CONTENDERS = ("kept", "earlier")


@contextlib.contextmanager
def layout(contender: str):
    """The convolutions' conversion to channels-last as it is ("kept") or off ("earlier")."""
    conversion = volume_layout.channels_last_on_cpu
    if contender == "earlier":
        volume_layout.channels_last_on_cpu = lambda volume: volume
    try:
        yield
    finally:
        volume_layout.channels_last_on_cpu = conversion


def with_ratio(result: dict) -> dict:
    result["earlier_over_kept"] = result["median_s"]["earlier"] / result["median_s"]["kept"]
    return result


def training_case(case: StepCase, repeats: int) -> dict:
    result = with_ratio(alternating_steps(case, CONTENDERS, layout, repeats))
    return {"kind": "training step", **asdict(case), **result}


def inference_case(name: str, model, left, right, repeats: int) -> dict:
    result = with_ratio(alternating_inference(model, left, right, CONTENDERS, layout, repeats))
    return {"kind": "inference 375x1242", "name": name, "precision": "fp32", **result}


def cases(tiny: bool) -> list[StepCase]:
    """The paper network at 256x512 batch 1 and the default one, each in fp32 and bf16."""
    # bench_training_step's case builders read these two attributes
    settings = argparse.Namespace(params=read_params(), paper_crop=[256, 512])
    default = replace(default_case(settings), name="default")
    paper = paper_case(settings, batch=1, loss_variant=default.loss_variant)
    if tiny:  # batch 1 at the paper's crop (the smallest its pyramid pooling takes), small net
        paper = replace(paper, name="paper crop b1, width 8, maxdisp 48", width=8, maxdisp=48)
    return [replace(case, name=f"{case.name} {precision}", precision=precision)
            for case in (paper, default) for precision in ("fp32", "bf16")]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--tiny", action="store_true",
                        help="smoke test: a small network at batch 1, no inference, written to "
                             "the temp folder")
    args = parser.parse_args()
    repeats = 1 if args.tiny else args.repeats
    results = []
    for case in cases(args.tiny):
        results.append(training_case(case, repeats))
    if not args.tiny:
        left, right, _ = kitti_size_pair()
        for name, (model, _) in networks().items():
            results.append(inference_case(name, model, left, right, repeats))
    for result in results:
        label = result.get("name")
        median = result["median_s"]
        print(f"{result['kind']}, {label}: kept {median['kept']:.3f} s, earlier "
              f"{median['earlier']:.3f} s: {result['earlier_over_kept']:.2f}x")
    results_dir = Path(tempfile.gettempdir()) if args.tiny else PROJECT / "bench" / "results"
    write_report(results_dir / "volume_layout.json",
                 {"machine": machine_description(), "command": command_line(),
                  "results": results})


if __name__ == "__main__":
    main()
