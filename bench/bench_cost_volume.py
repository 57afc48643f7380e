"""Benchmark: PSMNet cost volume built by a loop of in-place writes vs the vectorised build.

Times the forward build and the backward pass (a random upstream gradient) of each and prints
the medians of several repeats; writes them to bench/results/cost_volume.json. The default
size is the original training crop (256x512 input -> 64x128 features, 32 channels, maxdisp 192
-> 48 levels).

    .venv/bin/python bench/bench_cost_volume.py [--repeats 5] [--device cpu] [--threads 1]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import torch

from pipeline.models.cost_volume import build_concat_cost_volume, build_concat_cost_volume_loop

BUILDERS = {"loop": build_concat_cost_volume_loop, "vectorised": build_concat_cost_volume}
DEFAULT_OUTPUT = Path(__file__).resolve().parent / "results" / "cost_volume.json"


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_once(builder, left, right, num_levels, upstream) -> tuple[float, float]:
    """Seconds for one forward build and for its backward."""
    device = left.device
    left.grad = right.grad = None
    synchronize(device)
    start = time.perf_counter()
    volume = builder(left, right, num_levels)
    synchronize(device)
    built = time.perf_counter()
    volume.backward(upstream)
    synchronize(device)
    return built - start, time.perf_counter() - built


def run(args) -> dict:
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    generator = torch.Generator().manual_seed(0)
    shape = (args.batch, args.channels, args.height, args.width)
    left = torch.randn(shape, generator=generator).to(device).requires_grad_()
    right = torch.randn(shape, generator=generator).to(device).requires_grad_()
    upstream = torch.randn(args.batch, 2 * args.channels, args.levels, args.height, args.width,
                           generator=generator).to(device)

    results = {}
    for name, builder in BUILDERS.items():
        time_once(builder, left, right, args.levels, upstream)  # warm-up: allocator, kernels
        forward, backward = [], []
        for _ in range(args.repeats):
            seconds_forward, seconds_backward = time_once(builder, left, right, args.levels,
                                                          upstream)
            forward.append(seconds_forward)
            backward.append(seconds_backward)
        totals = [f + b for f, b in zip(forward, backward, strict=True)]
        results[name] = {
            "forward_s_median": statistics.median(forward),
            "backward_s_median": statistics.median(backward),
            "total_s_median": statistics.median(totals),
            "total_s_all": totals,
        }
        print(f"{name:>10}: forward {results[name]['forward_s_median']:.4f} s, "
              f"backward {results[name]['backward_s_median']:.4f} s, "
              f"total {results[name]['total_s_median']:.4f} s (median of {args.repeats})")

    speedup = results["loop"]["total_s_median"] / results["vectorised"]["total_s_median"]
    backward_speedup = (results["loop"]["backward_s_median"]
                        / results["vectorised"]["backward_s_median"])
    print(f"vectorised is {speedup:.1f}x faster forward+backward "
          f"({backward_speedup:.1f}x on backward alone)")
    return {
        "features_shape": list(shape),
        "num_levels": args.levels,
        "repeats": args.repeats,
        "device": str(device),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "machine": platform.machine(),
        "results": results,
        "speedup_total": speedup,
        "speedup_backward": backward_speedup,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--channels", type=int, default=32)
    parser.add_argument("--height", type=int, default=64, help="feature height (input / 4)")
    parser.add_argument("--width", type=int, default=128, help="feature width (input / 4)")
    parser.add_argument("--levels", type=int, default=48, help="disparity levels (maxdisp / 4)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--threads", type=int, default=0,
                        help="CPU threads for torch (0: torch's default)")
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT)
    args = parser.parse_args()

    report = run(args)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
