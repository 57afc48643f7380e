"""Benchmark: CPU time per stereo pair of the ONNX export (onnxruntime) against PyTorch.

For each case, exports the model with pipeline.onnx_export at the case's fixed size, then
times one pair (1, 3, H, W) through onnxruntime and through PyTorch (eval mode, no_grad, the
padded input `lrstereo predict` gives the network) in one process, alternating the two (and
which goes first) so that a busy machine slows both alike. Both run on the CPU with the same
number of threads (onnxruntime's intra-op threads = torch's, not spinning between runs), for
each count of --threads: on a shared machine 1 thread is the fairer figure, as an OpenMP team of
2 on 2 busy cores waits on whichever of its threads is descheduled. Figures: the median of --repeats after --warmup calls of each; also the export time,
the file size and |ONNX - PyTorch| on the timed pair (max, 99.9th percentile, mean; random
weights make the max large: near-ties of a one-hot softmax flip, see pipeline/onnx_export.py).
Results: bench/results/onnx.json.

Cases: `default` is params.yaml's network (width 8, 1 hourglass, maxdisp 128) at the default
run's 128x416 images; `kitti` the same network at 384x1248 (KITTI's 375x1242 padded to 16);
`paper` the paper's network (width 32, 3 hourglasses, maxdisp 192) at 384x1248 (minutes).
Where the time goes (profiled at 384x1248, 1 thread): onnxruntime spends ~3.1 of its ~4.5 s in
the one Softmax over the disparity levels (axis 1 of (1, 128, H, W): it transposes the volume
to softmax over the last axis and back), PyTorch 0.24 s. Written as exp(x - max) / sum in
psmnet.py the same graph ran in 1.5 s (PyTorch: 2.3 s), with the same differences.

Weights: --checkpoint (a model.pt) where it exists and holds the case's network, else random
weights (seed 0); timings do not depend on the weights, the differences do.

    .venv/bin/python bench/bench_onnx.py [--cases default kitti] [--repeats 7] [--threads 1 2]
"""

from __future__ import annotations

import argparse
import os
import shlex
import statistics
import sys
import tempfile
import time
from datetime import date
from pathlib import Path

import numpy as np
import torch
from bench_common import PROJECT, machine_description, read_params, write_report

DEFAULT_OUTPUT = PROJECT / "bench" / "results" / "onnx.json"
KITTI_SIZE = (384, 1248)


def case_settings(name: str, params: dict) -> dict:
    """The network and input size of a case (see the module docstring)."""
    default_model = {key: params["model"][key] for key in ("maxdisp", "width", "num_hourglasses")}
    default_size = (params["synth"]["height"], params["synth"]["width"])
    cases = {
        "default": (default_model, default_size),
        "kitti": (default_model, KITTI_SIZE),
        "paper": ({"maxdisp": 192, "width": 32, "num_hourglasses": 3}, KITTI_SIZE),
    }
    model, size = cases[name]
    return {"model": model, "size": list(size)}


def load_case_model(settings: dict, checkpoint: Path | None):
    """(model in eval mode on the CPU, description of its weights)."""
    from pipeline.engine.stereo_prediction import load_model
    from pipeline.engine.training_config import ModelConfig, build_model

    if checkpoint is not None and checkpoint.is_file():
        model, config = load_model(checkpoint, "cpu")
        if all(getattr(config, key) == value for key, value in settings["model"].items()):
            return model, str(checkpoint)
    torch.manual_seed(0)
    return build_model(ModelConfig(**settings["model"])).eval(), "random (seed 0)"


def timing_session(path):
    """An onnxruntime CPU session with torch's thread count, its threads not spinning: a
    thread pool that spins on after a run would take CPU from the PyTorch run timed next."""
    import onnxruntime

    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = torch.get_num_threads()
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def time_alternating(functions: dict, repeats: int, warmup: int) -> dict:
    """{name: {"median_s", "all_s"}}: each function timed `repeats` times, interleaved; the
    order within a round flips every round."""
    names = list(functions)
    for _ in range(warmup):
        for name in names:
            functions[name]()
    seconds = {name: [] for name in names}
    for round_index in range(repeats):
        order = names if round_index % 2 == 0 else names[::-1]
        for name in order:
            start = time.perf_counter()
            functions[name]()
            seconds[name].append(time.perf_counter() - start)
    return {name: {"median_s": statistics.median(values), "all_s": values}
            for name, values in seconds.items()}


def run_case(name: str, args) -> dict:
    from pipeline.onnx_export import (
        export_onnx,
        onnx_disparity,
        prepare_pair,
        random_pair,
        torch_disparity,
    )

    settings = case_settings(name, args.params)
    height, width = settings["size"]
    model, weights = load_case_model(settings, args.checkpoint)
    left, right, _ = prepare_pair(*random_pair(height, width), height, width)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"{name}.onnx"
        start = time.perf_counter()
        # tolerance: random weights can exceed the command's default (see pipeline/onnx_export.py)
        export_onnx(model, path, height, width, tolerance=float("inf"))
        export_s = time.perf_counter() - start
        onnx_bytes = path.stat().st_size
        session = timing_session(path)
        expected = torch_disparity(model, left, right)
        difference = np.abs(onnx_disparity(session, left, right).astype(np.float64) - expected)
        timings = time_alternating({
            "pytorch": lambda: torch_disparity(model, left, right),
            "onnxruntime": lambda: onnx_disparity(session, left, right),
        }, args.repeats, args.warmup)
    ratio = timings["onnxruntime"]["median_s"] / timings["pytorch"]["median_s"]
    print(f"{name} ({settings['model']}, {width}x{height}, {torch.get_num_threads()} threads, "
          f"weights {weights}): PyTorch "
          f"{timings['pytorch']['median_s']:.3f} s, onnxruntime "
          f"{timings['onnxruntime']['median_s']:.3f} s per pair (ratio {ratio:.2f}); export "
          f"{export_s:.0f} s; |diff| max {difference.max():.2g} px, mean "
          f"{difference.mean():.2g} px", flush=True)
    return {"case": name, **settings, "weights": weights, "export_s": export_s,
            "onnx_bytes": onnx_bytes, "max_abs_diff_px": float(difference.max()),
            "p999_abs_diff_px": float(np.quantile(difference, 0.999)),
            "mean_abs_diff_px": float(difference.mean()), **timings,
            "onnxruntime_over_pytorch": ratio}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", choices=("default", "kitti", "paper"),
                        default=["default", "kitti"])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2],
                        help="torch and onnxruntime threads; each count is one run of the cases")
    parser.add_argument("--checkpoint", type=Path, default=PROJECT / "models/finetune/model.pt",
                        help="a model.pt to time (used where its network is the case's)")
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT)
    parser.add_argument("--note", default="", help="recorded with the figures (e.g. the load)")
    args = parser.parse_args()
    args.params = read_params()

    import onnxruntime

    machine = machine_description(torch.device("cpu"))
    machine["onnxruntime"] = onnxruntime.__version__
    del machine["torch_threads"]  # per result: --threads
    print(f"{machine['cpu_model']}, {machine['cpu_count']} cores, torch {machine['torch']}, "
          f"onnxruntime {onnxruntime.__version__}", flush=True)
    load_before = os.getloadavg()
    results = []
    for threads in args.threads:
        torch.set_num_threads(threads)
        results.extend({"threads": threads, **run_case(name, args)} for name in args.cases)
    machine["load_average_1_5_15_min"] = {"before": load_before, "after": os.getloadavg()}

    report = {
        "date": date.today().isoformat(),
        "command": shlex.join([".venv/bin/python", "bench/bench_onnx.py", *sys.argv[1:]]),
        "machine": machine,
        "note": args.note,
        "repeats": args.repeats,
        "warmup": args.warmup,
        "timed": "one pair (1, 3, H, W), random images; PyTorch: model(left, right) under "
                 "no_grad; onnxruntime: InferenceSession.run, CPU provider, same threads, "
                 "no spinning; the two alternate",
        "results": results,
    }
    write_report(args.output, report)


if __name__ == "__main__":
    main()
