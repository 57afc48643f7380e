"""Benchmark: the original PSMNet network code against this project's, one training step each.

The figure of record for speed (issue 14). The original network (JiaRenChang/PSMNet,
models/stackhourglass.py, MIT) is imported at run time from `../shared/anchors/psmnet-official`
next to the repository (`--original-code`); it is never copied into the project. Ours is
`pipeline.models.PSMNet(maxdisp, width=32, num_hourglasses=3)`: the same module names, so the
original's random weights load into it with `load_state_dict(strict=True)` (checked), and both
start from identical weights. Our default align_corners=False is what the original's
`F.upsample` calls mean in today's PyTorch (tests/test_published_weights.py: with the
published weights ours gives the original's maps within 1e-2 px: 2.7e-3 px today).

Training step, the same for both: forward in train mode (three outputs), PSMNet's loss
(smooth-L1 over pixels with 0 < gt < maxdisp, weights 0.5 / 0.7 / 1.0, as its main.py),
backward, an Adam step (each model its own Adam, lr 1e-3, betas 0.9 / 0.999). Inputs: random
images and a random valid disparity map, the same tensors for both and for every step.

Timing: both models in ONE process, alternating step by step (the order flips every repeat),
so that a busy machine slows both alike; one warm-up step each, then `--repeats` timed
alternations; the median of each. The ratio original / ours comes with a 95 % t interval over
the alternations: each alternation's two adjacent steps give one ratio, and the interval is
that of the mean log ratio (exponentiated), so a target such as 2x holds only when the
interval's lower end clears it. The warm-up step also checks that both compute the same
thing: its loss and its final disparity map, original against ours.

Peak memory: one process cannot tell the two apart, so each model gets a fresh process that
imports, builds that model alone and runs 2 steps, all before the timing (from a parent that
holds little): on the CPU its own peak RSS, VmHWM (ru_maxrss, recorded too, would start at the
parent's RSS: Linux keeps it across execve), with the baseline after imports;
torch.cuda.max_memory_allocated on CUDA.

FLOPs (unless --no-flops): one training step under torch.utils.flop_counter.FlopCounterMode
(convolutions and matmuls, forward and backward; the Adam update is not counted), and the
fraction of this device's fp32 peak it reaches, the peak taken as a 4096x4096 matmul's GFLOP/s.

    .venv/bin/python bench/bench_vs_original.py [--repeats 5] [--batches 1 2]   # ~15 min, 2 cores
    .venv/bin/python bench/bench_vs_original.py --tiny    # smoke test, 256x256 / maxdisp 48

Results: bench/results/vs_original.json (the machine, the command, every step time). The
functions `import_original`, `build_pair`, `measure_case` and `measure_memory` are shared with
bench/device_check.py.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import shlex
import statistics
import sys
import tempfile
import time
import warnings
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path

import torch
import torch.nn.functional as F
from common import (
    PROJECT,
    default_device,
    machine_description,
    machine_label,
    peak_memory_mb,
    run_in_fresh_process,
    synchronize,
)

from pipeline.host_memory import keep_freed_memory
from study.analysis import t_interval

DEFAULT_OUTPUT = PROJECT / "bench" / "results" / "vs_original.json"
# Next to the repository (the shared anchors of this workplace and of CI checkouts).
ORIGINAL_CODE = PROJECT.parent / "shared" / "anchors" / "psmnet-official"
ORIGINAL_COMMIT = "87ac9093afbf6545c093bd9d26c5ffd66e49a7b8"  # its README names this commit
OUTPUT_WEIGHTS = (0.5, 0.7, 1.0)  # PSMNet's main.py: pred1, pred2, pred3
LEARNING_RATE, ADAM_BETAS = 1e-3, (0.9, 0.999)  # PSMNet's main.py
MODELS = ("original", "ours")
# ours again under bf16 autocast (runtime.precision bf16), from the same weights and inputs
OURS_BF16 = "ours_bf16"
# ours again with runtime.activation_checkpointing on (fp32, and bf16 with --bf16)
OURS_CHECKPOINTED = "ours_checkpointed"
OURS_BF16_CHECKPOINTED = "ours_bf16_checkpointed"
# each of our variants: (runtime.precision, runtime.activation_checkpointing)
OUR_VARIANTS = {
    "ours": ("fp32", False),
    OURS_BF16: ("bf16", False),
    OURS_CHECKPOINTED: ("fp32", True),
    OURS_BF16_CHECKPOINTED: ("bf16", True),
}


def model_names(bf16: bool = False, activation_checkpointing: bool = False) -> tuple[str, ...]:
    """The models a run compares: the original and ours, plus the variants asked for."""
    names = [*MODELS]
    if bf16:
        names.append(OURS_BF16)
    if activation_checkpointing:
        names.append(OURS_CHECKPOINTED)
        if bf16:
            names.append(OURS_BF16_CHECKPOINTED)
    return tuple(names)


@dataclass(frozen=True)
class VsCase:
    """One input size to compare the two networks at."""

    height: int
    width: int
    maxdisp: int
    batch: int

    @property
    def name(self) -> str:
        return f"{self.height}x{self.width} maxdisp {self.maxdisp} batch {self.batch}"


PAPER_CASE = VsCase(height=256, width=512, maxdisp=192, batch=1)
# The smoke tests' case: 256 x 256 is the smallest input the original takes (its SPP pools
# 64-px windows at 1/4); there a batch of 1 leaves one value per channel for the SPP's
# BatchNorm, which fails in train mode: batch 2.
TINY_CASE = VsCase(height=256, width=256, maxdisp=48, batch=2)


# --- the two networks -----------------------------------------------------------------------

def import_original(code_dir: Path, device: torch.device):
    """The original's PSMNet class (models.stackhourglass), imported from `code_dir`.

    On the CPU its `.cuda()` calls (cost volume, disparity levels) become no-ops; this patch of
    torch.Tensor.cuda lasts for the rest of the process (a bench process, nothing else in it).
    """
    code_dir = Path(code_dir)
    if not (code_dir / "models" / "stackhourglass.py").is_file():
        raise FileNotFoundError(
            f"the original PSMNet code is not at {code_dir} (expected models/stackhourglass.py; "
            f"it lives in ../shared/anchors/psmnet-official next to the repository): pass "
            f"--original-code"
        )
    if device.type != "cuda":
        torch.Tensor.cuda = lambda self, *args, **kwargs: self
    if str(code_dir) not in sys.path:
        sys.path.insert(0, str(code_dir))
    # F.upsample is deprecated; the original calls it throughout.
    warnings.filterwarnings("ignore", message=".*upsample.*", category=UserWarning)
    from models.stackhourglass import PSMNet as OriginalPSMNet

    return OriginalPSMNet


def build_ours(maxdisp: int, activation_checkpointing: bool = False):
    from pipeline.models import PSMNet

    model = PSMNet(maxdisp=maxdisp, width=32, num_hourglasses=3)
    model.activation_checkpointing = activation_checkpointing  # runtime.activation_checkpointing
    return model


def build_pair(case: VsCase, device: torch.device, code_dir: Path, seed: int = 0):
    """(original, ours, load report): ours holds the original's random weights, loaded strictly."""
    original_class = import_original(code_dir, device)
    torch.manual_seed(seed)
    original = original_class(case.maxdisp)
    ours = build_ours(case.maxdisp)
    state = original.state_dict()
    result = ours.load_state_dict(state, strict=True)  # raises on any missing/unexpected key
    ours_state = ours.state_dict()
    report = {
        "strict": True,
        "missing_keys": list(result.missing_keys),
        "unexpected_keys": list(result.unexpected_keys),
        "tensors": len(state),
        "same_keys_in_order": list(state) == list(ours_state),
        "identical_after_load": all(torch.equal(state[key], ours_state[key]) for key in state),
        "parameters": sum(p.numel() for p in ours.parameters()),
    }
    if report["missing_keys"] or report["unexpected_keys"] or not report["identical_after_load"]:
        raise RuntimeError(f"the original's weights did not load into ours exactly: {report}")
    return original.to(device).train(), ours.to(device).train(), report


def random_inputs(case: VsCase, device: torch.device, seed: int = 0) -> dict:
    """Random images and a random valid disparity map in (1, maxdisp - 1)."""
    generator = torch.Generator().manual_seed(seed)
    shape = (case.batch, case.height, case.width)
    inputs = {
        "left": torch.randn(case.batch, 3, case.height, case.width, generator=generator),
        "right": torch.randn(case.batch, 3, case.height, case.width, generator=generator),
        "disparity": torch.rand(shape, generator=generator) * (case.maxdisp - 2) + 1,
    }
    return {name: value.to(device) for name, value in inputs.items()}


def psmnet_loss(outputs, truth: torch.Tensor, maxdisp: int) -> torch.Tensor:
    """PSMNet's training loss: smooth-L1 means over 0 < gt < maxdisp, weighted 0.5/0.7/1.0."""
    if len(outputs) != len(OUTPUT_WEIGHTS):
        raise ValueError(f"expected the three training-mode outputs, got {len(outputs)}")
    mask = (truth > 0) & (truth < maxdisp)
    return sum(weight * F.smooth_l1_loss(output[mask], truth[mask], reduction="mean")
               for weight, output in zip(OUTPUT_WEIGHTS, outputs))


def make_step(model, maxdisp: int, precision: str = "fp32"):
    """One training step on `inputs` with the model's own Adam: returns (loss, final map).
    precision: the forward pass's, as the trainer's runtime.precision (fp32 or bf16)."""
    from pipeline.runtime import autocast

    optimizer = torch.optim.Adam(model.parameters(), lr=LEARNING_RATE, betas=ADAM_BETAS)
    device = next(model.parameters()).device

    def step(inputs: dict):
        optimizer.zero_grad(set_to_none=True)
        with autocast(precision, device):
            outputs = model(inputs["left"], inputs["right"])
        # both return (B, H, W) maps; squeeze a channel dim if one ever appears
        outputs = tuple(output.reshape(inputs["disparity"].shape) for output in outputs)
        loss = psmnet_loss(outputs, inputs["disparity"], maxdisp)
        loss.backward()
        optimizer.step()
        return float(loss.detach()), outputs[-1].detach()

    return step


# --- timing, memory, FLOPs ------------------------------------------------------------------

def timed(function, device: torch.device):
    synchronize(device)
    start = time.perf_counter()
    value = function()
    synchronize(device)
    return time.perf_counter() - start, value


def measure_case(case: VsCase, repeats: int, device: torch.device, code_dir: Path,
                 flops: bool = False, log=print, bf16: bool = False,
                 activation_checkpointing: bool = False) -> dict:
    """Both networks in this process, identical weights and inputs, steps alternating (with
    `bf16` and/or `activation_checkpointing`, ours again under bf16 autocast and/or with
    activation checkpointing, each a copy of the same weights, in the same alternation)."""
    original, ours, load_report = build_pair(case, device, code_dir)
    inputs = random_inputs(case, device)
    names = model_names(bf16, activation_checkpointing)
    models = {"original": original, "ours": ours}
    steps = {"original": make_step(original, case.maxdisp)}
    for name in names[1:]:
        precision, checkpointing = OUR_VARIANTS[name]
        if name != "ours":
            models[name] = copy.deepcopy(ours)
        models[name].activation_checkpointing = checkpointing
        steps[name] = make_step(models[name], case.maxdisp, precision)

    warmup, first_maps = {}, {}
    for name in names:
        seconds, (loss, final_map) = timed(lambda name=name: steps[name](inputs), device)
        warmup[name] = {"seconds": seconds, "loss": loss}
        first_maps[name] = final_map
        log(f"  warm-up {name}: {seconds:.3f} s, loss {loss:.6f}")
    first_step = {
        "loss": {name: warmup[name]["loss"] for name in names},
        "loss_difference": abs(warmup["original"]["loss"] - warmup["ours"]["loss"]),
        "final_map_max_abs_difference_px": float(
            (first_maps["original"] - first_maps["ours"]).abs().max()),
    }

    if bf16:
        first_step["bf16_final_map_max_abs_difference_px"] = float(
            (first_maps[OURS_BF16] - first_maps["ours"]).abs().max())
        first_step["bf16_final_map_mean_abs_difference_px"] = float(
            (first_maps[OURS_BF16] - first_maps["ours"]).abs().mean())
    del first_maps

    seconds = {name: [] for name in names}
    losses = {name: [] for name in names}
    for repeat in range(repeats):
        order = names if repeat % 2 == 0 else names[::-1]
        for name in order:
            elapsed, (loss, _) = timed(lambda name=name: steps[name](inputs), device)
            seconds[name].append(elapsed)
            losses[name].append(loss)
        log(f"  repeat {repeat + 1}/{repeats}: "
            + ", ".join(f"{name} {seconds[name][-1]:.3f} s" for name in names))

    medians = {name: statistics.median(values) for name, values in seconds.items()}
    paired_ratio = {name: paired_ratio_of(seconds["original"], seconds[name])
                    for name in names if name != "original"}
    # what checkpointing costs: its step against the same precision's plain step, paired
    checkpointing_cost = {
        name: paired_ratio_of(seconds[name], seconds[plain])
        for name, plain in ((OURS_CHECKPOINTED, "ours"), (OURS_BF16_CHECKPOINTED, OURS_BF16))
        if name in names}
    result = {
        "case": asdict(case),
        "name": case.name,
        "repeats": repeats,
        "weights": load_report,
        "first_step": first_step,
        "warmup": warmup,
        "median_s": medians,
        "all_s": seconds,
        "losses": losses,
        "ratio_original_over_ours": medians["original"] / medians["ours"],
        "ratio_original_over": {name: medians["original"] / medians[name] for name in names},
        "paired_ratio_original_over": paired_ratio,
        "checkpointing_time_cost": checkpointing_cost,
        "samples_per_s": {name: case.batch / value for name, value in medians.items()},
    }
    if flops:
        result["flops"] = {name: count_step_flops(steps[name], inputs) for name in names}
    return result


def paired_ratio_of(original_s: list[float], ours_s: list[float]) -> dict:
    """original / ours over the alternations: the geometric mean of each alternation's ratio
    and its 95 % t interval (of the mean log ratio; None below two alternations)."""
    logs = [math.log(original / ours) for original, ours in zip(original_s, ours_s, strict=True)]
    interval = t_interval(logs)
    return {"per_alternation": [math.exp(value) for value in logs],
            "geometric_mean": math.exp(statistics.fmean(logs)),
            "interval_95": None if interval is None else [math.exp(end) for end in interval]}


def count_step_flops(step, inputs: dict) -> int:
    """FLOPs of one training step as FlopCounterMode counts them (conv/matmul, fwd + bwd)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        step(inputs)
    return int(counter.get_total_flops())


def matmul_gflops(device: torch.device, size: int = 4096, repeats: int = 5,
                  dtype: torch.dtype = torch.float32) -> dict:
    """GFLOP/s of a size x size matmul in `dtype` (the device's practical peak for it)."""
    a = torch.randn(size, size, device=device, dtype=dtype)
    b = torch.randn(size, size, device=device, dtype=dtype)
    torch.matmul(a, b)  # warm-up
    seconds = [timed(lambda: torch.matmul(a, b), device)[0] for _ in range(repeats)]
    median = statistics.median(seconds)
    return {"size": size, "dtype": str(dtype).removeprefix("torch."), "median_s": median,
            "all_s": seconds,
            "gflops": 2 * size**3 / median / 1e9}


def vm_hwm_mb() -> float | None:
    """This process's own peak RSS (VmHWM of /proc/self/status), None where there is none.

    Unlike ru_maxrss it starts afresh at exec: Linux preserves ru_maxrss across execve, so a
    spawned child's ru_maxrss starts at its parent's RSS at fork time (a child spawned by a
    4 GB parent read 4 GB before building anything)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024  # kB
    except (OSError, ValueError, IndexError):
        pass
    return None


def measure_memory(model_name: str, case: VsCase, device_name: str, code_dir: str,
                   threads: int, steps: int = 2) -> dict:
    """Peak memory of a process that builds `model_name` alone and runs `steps` steps.

    Run in a fresh process by the caller (run_in_fresh_process). On the CPU the peak is the
    process's VmHWM (its own peak RSS); ru_maxrss is recorded next to it."""
    if threads > 0:
        torch.set_num_threads(threads)
    device = torch.device(device_name)
    baseline = vm_hwm_mb() or peak_memory_mb(device)  # after importing torch and the project
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    torch.manual_seed(0)
    precision = "fp32"
    if model_name == "original":
        model = import_original(Path(code_dir), device)(case.maxdisp)
    else:
        precision, checkpointing = OUR_VARIANTS[model_name]
        model = build_ours(case.maxdisp, checkpointing)
    model = model.to(device).train()
    step = make_step(model, case.maxdisp, precision)
    inputs = random_inputs(case, device)
    seconds = [timed(lambda: step(inputs), device)[0] for _ in range(steps)]
    if device.type == "cuda":
        return {"model": model_name, "steps": steps, "step_s": seconds,
                "peak_memory_mb": peak_memory_mb(device), "baseline_mb": 0.0,
                "measure": "torch.cuda.max_memory_allocated"}
    hwm = vm_hwm_mb()
    return {"model": model_name, "steps": steps, "step_s": seconds,
            "peak_memory_mb": hwm if hwm is not None else peak_memory_mb(device),
            "ru_maxrss_mb": peak_memory_mb(device), "baseline_mb": baseline,
            "measure": "VmHWM of the process" if hwm is not None else "ru_maxrss of the process"}


def memory_of_both(case: VsCase, device_name: str, code_dir: Path, threads: int,
                   steps: int = 2, log=print, bf16: bool = False,
                   activation_checkpointing: bool = False) -> dict:
    results = {}
    for name in model_names(bf16, activation_checkpointing):
        result = run_in_fresh_process(measure_memory, name, case, device_name, str(code_dir),
                                      threads, steps)
        results[name] = result
        if "error" in result:
            log(f"  memory {name}: {result['error']}")
        else:
            log(f"  memory {name}: peak {result['peak_memory_mb']:.0f} MB "
                f"(baseline {result['baseline_mb']:.0f} MB)")
    return results


# --- main -----------------------------------------------------------------------------------

def command_line() -> str:
    """The command as run, with paths inside the repository made relative to it."""
    def shown(path: str) -> str:
        try:
            return str(Path(path).absolute().relative_to(PROJECT))
        except ValueError:
            return path

    return " ".join(shlex.quote(part) for part in
                    [shown(sys.executable), shown(sys.argv[0]), *sys.argv[1:]])


def parse_args():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="timed alternations per case")
    parser.add_argument("--size", type=int, nargs=2, metavar=("H", "W"),
                        default=[PAPER_CASE.height, PAPER_CASE.width])
    parser.add_argument("--maxdisp", type=int, default=PAPER_CASE.maxdisp)
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--memory-steps", type=int, default=2,
                        help="steps of each fresh memory process")
    parser.add_argument("--no-memory", action="store_true", help="skip the memory processes")
    parser.add_argument("--no-flops", action="store_true", help="skip the FLOP count")
    parser.add_argument("--activation-checkpointing", action="store_true",
                        help="also ours with runtime.activation_checkpointing on (fp32, and "
                             "bf16 with --bf16), in the same alternation: its time cost "
                             "against the plain step, its memory")
    parser.add_argument("--bf16", action="store_true",
                        help="also ours under bf16 autocast (runtime.precision bf16), in the "
                             "same alternation, against the bf16 matmul peak")
    parser.add_argument("--original-code", type=Path, default=ORIGINAL_CODE)
    parser.add_argument("--device", default=default_device())
    parser.add_argument("--threads", type=int, default=0,
                        help="CPU threads for torch (0: torch's default)")
    parser.add_argument("--keep-freed-memory", action="store_true",
                        help="glibc keeps freed memory in this process (runtime."
                             "keep_freed_memory), for both networks alike; the fresh memory "
                             "processes run without it")
    parser.add_argument("--note", default="",
                        help="recorded with the figures, e.g. what else ran on the machine")
    parser.add_argument("--tiny", action="store_true",
                        help="smoke test: 256x256, maxdisp 48, batch 2, 1 repeat")
    parser.add_argument("--output", type=Path, default=None,
                        help=f"default {DEFAULT_OUTPUT.relative_to(PROJECT)} "
                             "(--tiny: a file in the temp folder)")
    args = parser.parse_args()
    if args.tiny:
        args.size, args.maxdisp = [TINY_CASE.height, TINY_CASE.width], TINY_CASE.maxdisp
        args.batches, args.repeats = [TINY_CASE.batch], 1
    if args.output is None:
        args.output = (Path(tempfile.gettempdir()) / "vs_original_tiny.json" if args.tiny
                       else DEFAULT_OUTPUT)
    return args


def main() -> None:
    args = parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    started = time.perf_counter()
    report = {
        "machine": {**machine_description(device), "load_average_at_start": list(os.getloadavg())},
        "command": command_line(),
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "note": args.note,
        "tiny": args.tiny,
        "original_code": {"path": str(args.original_code), "commit": ORIGINAL_COMMIT},
        "step": "forward (train mode, 3 outputs) + PSMNet smooth-L1 loss (0.5/0.7/1.0, "
                "0 < gt < maxdisp) + backward + Adam (lr 1e-3)",
        "activation_checkpointing": args.activation_checkpointing,
        # process-wide: it acts on the original's steps as on ours
        "keep_freed_memory": keep_freed_memory() if args.keep_freed_memory else False,
        "cases": [],
    }
    print(f"machine: {machine_label(report['machine'])}; "
          f"load average {report['machine']['load_average_at_start']}")

    def write() -> None:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(json.dumps(report, indent=2) + "\n")

    cases = [VsCase(*args.size, args.maxdisp, batch) for batch in args.batches]
    # memory first, each model in a fresh process, while this one holds nothing big
    memory = {}
    for case in cases:
        print(f"memory, {case.name}:")
        memory[case] = ({} if args.no_memory else
                        memory_of_both(case, args.device, args.original_code, args.threads,
                                       args.memory_steps, bf16=args.bf16,
                                       activation_checkpointing=args.activation_checkpointing))
    if not args.no_flops:
        report["matmul_fp32"] = matmul_gflops(device, size=1024 if args.tiny else 4096)
        print(f"fp32 matmul {report['matmul_fp32']['size']}: "
              f"{report['matmul_fp32']['gflops']:.1f} GFLOP/s")
        if args.bf16:
            report["matmul_bf16"] = matmul_gflops(device, size=1024 if args.tiny else 4096,
                                                  dtype=torch.bfloat16)
            print(f"bf16 matmul: {report['matmul_bf16']['gflops']:.1f} GFLOP/s")
    for case in cases:
        print(f"{case.name}:")
        result = measure_case(case, args.repeats, device, args.original_code,
                              flops=not args.no_flops, bf16=args.bf16,
                              activation_checkpointing=args.activation_checkpointing)
        result["peak_memory"] = memory[case]
        if "flops" in result:
            peaks = {name: report["matmul_bf16" if OUR_VARIANTS.get(name, ("fp32",))[0] == "bf16"
                                  else "matmul_fp32"]["gflops"]
                     for name in result["flops"]}
            result["gflops_per_s"] = {name: result["flops"][name] / result["median_s"][name] / 1e9
                                      for name in result["flops"]}
            # each against its own precision's peak: bf16 against the bf16 matmul's
            result["fraction_of_matmul_peak"] = {name: value / peaks[name] for name, value
                                                 in result["gflops_per_s"].items()}
        report["cases"].append(result)
        medians = result["median_s"]
        print(f"  median: original {medians['original']:.3f} s/step, ours "
              f"{medians['ours']:.3f} s/step, original/ours "
              f"{result['ratio_original_over_ours']:.2f}"
              + (f", ours bf16 {medians[OURS_BF16]:.3f} s/step, original/ours bf16 "
                 f"{result['ratio_original_over'][OURS_BF16]:.2f}" if args.bf16 else "")
              + "; paired ratio " + ", ".join(
                  f"{name} {ratio['geometric_mean']:.2f}"
                  + ("" if ratio["interval_95"] is None else
                     " [{:.2f}, {:.2f}]".format(*ratio["interval_95"]))
                  for name, ratio in result["paired_ratio_original_over"].items())
              + f"; first step: loss difference "
              f"{result['first_step']['loss_difference']:.2e}, final map max difference "
              f"{result['first_step']['final_map_max_abs_difference_px']:.2e} px")
        for name, cost in result["checkpointing_time_cost"].items():
            print(f"  {name}: {cost['geometric_mean']:.2f}x the plain step's time"
                  + ("" if cost["interval_95"] is None else
                     " [{:.2f}, {:.2f}]".format(*cost["interval_95"])))
        if "flops" in result:
            print("  " + ", ".join(
                f"{name} {result['flops'][name] / 1e9:.0f} GFLOP/step, "
                f"{100 * result['fraction_of_matmul_peak'][name]:.1f} % of the matmul peak"
                for name in result["flops"]))
        write()
    report["machine"]["load_average_at_end"] = list(os.getloadavg())
    report["total_seconds"] = time.perf_counter() - started
    write()
    print(f"wrote {args.output} ({report['total_seconds']:.0f} s)")


if __name__ == "__main__":
    main()
