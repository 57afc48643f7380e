"""What the bench scripts share: the project's root and params, the machine they ran on,
timing and peak memory, fresh processes for cases, and a training step's pieces.

Each script of bench/ runs as `python bench/<script>.py`, so this folder is first on sys.path
and `from common import ...` finds this module.
"""

from __future__ import annotations

import json
import multiprocessing
import resource
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import torch
import yaml

from pipeline.machine import cpu_flags, cpu_model, machine_description, machine_label

__all__ = [
    "FOCAL_BASELINE",
    "PROJECT",
    "TRAINING_STEP_RESULTS",
    "StepCase",
    "alternate",
    "build_model",
    "cpu_flags",
    "cpu_model",
    "default_device",
    "machine_description",
    "machine_label",
    "median_time",
    "peak_memory_mb",
    "random_batch",
    "read_params",
    "run_in_fresh_process",
    "synchronize",
]

PROJECT = Path(__file__).resolve().parents[1]
# bench_training_step's results, which bench_data_loading sets its loader rates against
TRAINING_STEP_RESULTS = PROJECT / "bench" / "results" / "training_step.json"
# Synthetic and KITTI f * B (px * m); only the depth terms of the loss use it.
FOCAL_BASELINE = 389.0


def write_report(path: Path, report: dict) -> None:
    """Write a benchmark's JSON record (making its folder) and say where."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {path}")


def read_params() -> dict:
    """The repository's params.yaml (the default configuration, one place for it)."""
    return yaml.safe_load((PROJECT / "params.yaml").read_text())


def default_device() -> str:
    return "cuda" if torch.cuda.is_available() else "cpu"


# --- timing and memory ------------------------------------------------------------------------

def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def peak_memory_mb(device: torch.device) -> float:
    """Peak memory so far: allocated GPU memory on CUDA, the process's peak RSS on the CPU."""
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux reports KiB


def median_time(function, repeats: int, device: torch.device, warmup: int = 1) -> dict:
    """Seconds per call of `function`: the median and every repeat, after `warmup` calls."""
    for _ in range(warmup):
        function()
    synchronize(device)
    seconds = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        synchronize(device)
        seconds.append(time.perf_counter() - start)
    return {"median_s": statistics.median(seconds), "all_s": seconds}


def alternate(functions: dict, repeats: int, setting) -> dict:
    """Contenders timed in one process: each one's first result (its warm-up call), then
    `repeats` rounds, the order flipping every round. `setting(contender)` is a context manager
    each call of that contender runs inside (the code switch being compared)."""
    first = {}
    for contender, function in functions.items():
        with setting(contender):
            first[contender] = function()
    seconds = {contender: [] for contender in functions}
    for repeat in range(repeats):
        order = list(functions) if repeat % 2 == 0 else list(reversed(functions))
        for contender in order:
            with setting(contender):
                start = time.perf_counter()
                functions[contender]()
                seconds[contender].append(time.perf_counter() - start)
    return {"first": first, "all_s": seconds,
            "median_s": {contender: statistics.median(times) for contender, times in seconds.items()}}


def run_in_fresh_process(function, *args):
    """function(*args) in a new spawned process: its own peak RSS; a crash becomes an error."""
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=context) as pool:
        try:
            return pool.submit(function, *args).result()
        except BrokenProcessPool:
            return {"error": "the process died (crashed or was killed) during this case"}
        except Exception as error:  # noqa: BLE001 - a failed case is a result to record
            return {"error": f"{type(error).__name__}: {error}"}


# --- a training step's pieces (bench_training_step and device_check) ----------------------------

@dataclass(frozen=True)
class StepCase:
    """One training-step configuration to time."""

    name: str
    width: int
    num_hourglasses: int
    maxdisp: int
    crop: tuple[int, int]
    batch: int
    loss_variant: str = "disp+fgbg"
    cost_volume: str = "vectorised"   # vectorised | loop (the original's in-place writes)
    precision: str = "fp32"           # fp32 | bf16 (autocast)
    channels_last: bool = False


def random_batch(case: StepCase, device: torch.device, seed: int = 0) -> dict:
    """A training batch of random images, disparities inside (0, maxdisp), 20 % foreground."""
    generator = torch.Generator().manual_seed(seed)
    height, width = case.crop
    shape = (case.batch, height, width)
    batch = {
        "left": torch.randn(case.batch, 3, height, width, generator=generator),
        "right": torch.randn(case.batch, 3, height, width, generator=generator),
        "disparity": torch.rand(shape, generator=generator) * (case.maxdisp - 2) + 1,
        "valid": torch.ones(shape, dtype=torch.bool),
        "foreground": torch.rand(shape, generator=generator) < 0.2,
        "focal_baseline": torch.full((case.batch,), FOCAL_BASELINE),
    }
    return {name: value.to(device) for name, value in batch.items()}


def build_model(case: StepCase, device: torch.device, seed: int = 0):
    from pipeline.models import PSMNet

    torch.manual_seed(seed)
    model = PSMNet(maxdisp=case.maxdisp, width=case.width, num_hourglasses=case.num_hourglasses)
    model = model.to(device).train()
    if case.channels_last:
        # channels_last for the 2D weights, its 3D form for the Conv3d weights (no one call
        # converts a model holding both).
        for parameter in model.parameters():
            if parameter.dim() == 4:
                parameter.data = parameter.data.contiguous(memory_format=torch.channels_last)
            elif parameter.dim() == 5:
                parameter.data = parameter.data.contiguous(memory_format=torch.channels_last_3d)
    return model
