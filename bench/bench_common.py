"""What the bench scripts share: the project's root and params, the machine they ran on, the
command line, the one writer of their result files, timing and peak memory, fresh processes
for cases, the original PSMNet code against ours, a training step with the project's loss, and
the tiny training settings of the engine tests (which tests/engine_train_helper.py imports
from here).

Each script of bench/ runs as `python bench/<script>.py`, so this folder is first on sys.path
and `from bench_common import ...` finds this module (a name no published package has). No
bench script imports another, nor anything under tests/: what two of them use lives here, once.
"""

from __future__ import annotations

import copy
import json
import multiprocessing
import resource
import shlex
import statistics
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import torch
import torch.nn.functional as F
import yaml

from pipeline.engine.training_config import ModelConfig, TrainConfig
from pipeline.losses import LossConfig
from pipeline.machine import cpu_flags, cpu_model, machine_description, machine_label
from study.statistics import log_ratio_interval

__all__ = [
    "ADAM_BETAS",
    "FOCAL_BASELINE",
    "LEARNING_RATE",
    "MODELS",
    "ORIGINAL_CODE",
    "ORIGINAL_COMMIT",
    "OURS_BF16",
    "OURS_BF16_CHECKPOINTED",
    "OURS_CHECKPOINTED",
    "OUR_VARIANTS",
    "PROJECT",
    "TINY_LOSS",
    "TINY_MODEL",
    "TINY_TRAIN",
    "StepCase",
    "VsCase",
    "alternate",
    "build_model",
    "build_ours",
    "build_pair",
    "command_line",
    "count_step_flops",
    "cpu_flags",
    "cpu_model",
    "default_case",
    "default_device",
    "device_with_threads",
    "import_original",
    "machine_description",
    "machine_label",
    "make_psmnet_step",
    "make_training_step",
    "measure_case",
    "measure_memory",
    "median_time",
    "memory_of_both",
    "model_names",
    "paired_ratio_of",
    "paper_case",
    "peak_memory_mb",
    "print_case",
    "psmnet_loss",
    "random_batch",
    "random_inputs",
    "read_params",
    "run_in_fresh_process",
    "synchronize",
    "timed",
    "vm_hwm_mb",
    "write_report",
]

PROJECT = Path(__file__).resolve().parents[1]
# Synthetic and KITTI f * B (px * m); only the depth terms of the loss use it.
FOCAL_BASELINE = 389.0


# --- the record: params, device, command, report ---------------------------------------------

def read_params() -> dict:
    """The repository's params.yaml (the default configuration, one place for it)."""
    return yaml.safe_load((PROJECT / "params.yaml").read_text())


def default_device() -> str:
    return "cuda" if torch.cuda.is_available() else "cpu"


def command_line() -> str:
    """The command as run, with paths inside the repository made relative to it."""
    def shown(path: str) -> str:
        try:
            return str(Path(path).absolute().relative_to(PROJECT))
        except ValueError:
            return path

    return " ".join(shlex.quote(part) for part in
                    [shown(sys.executable), shown(sys.argv[0]), *sys.argv[1:]])


def write_report(path: Path, report: dict, quiet: bool = False) -> None:
    """Write a benchmark's JSON record (making its folder) and, unless `quiet`, say where."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2) + "\n")
    if not quiet:
        print(f"wrote {path}")


# --- the engine tests' tiny training run (tests/engine_train_helper.py, device_check) ---------

# The tiny settings every engine test trains with (tests import them through
# tests/engine_train_helper.py); device_check's ddp and parity sections train with them too.
TINY_MODEL = ModelConfig(maxdisp=32, width=8, num_hourglasses=1)
TINY_LOSS = LossConfig(variant="disp+fgbg", maxdisp=32)
TINY_TRAIN = TrainConfig(epochs=2, lr=1e-3, milestones=(1,), batch_size=2, crop=(32, 64), seed=3,
                         workers=0, device="cpu", log_every=1)


# --- timing and memory ------------------------------------------------------------------------

def device_with_threads(device_name: str, threads: int) -> torch.device:
    """torch.device(device_name), torch's CPU threads set to `threads` where it is > 0."""
    if threads > 0:
        torch.set_num_threads(threads)
    return torch.device(device_name)


def print_case(label: str, result: dict, words) -> None:
    """One measured case on the console: its error, or `words(result)`."""
    print(f"{label}: {result['error'] if 'error' in result else words(result)}")


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def peak_memory_mb(device: torch.device) -> float:
    """Peak memory so far: allocated GPU memory on CUDA, the process's peak RSS on the CPU."""
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux reports KiB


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


def timed(function, device: torch.device):
    """(seconds, value) of one call of `function`, the device synchronised on both sides."""
    synchronize(device)
    start = time.perf_counter()
    value = function()
    synchronize(device)
    return time.perf_counter() - start, value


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


# --- the original PSMNet code against ours (bench_vs_original, bench_scaling, device_check) --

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
    """Our PSMNet at the paper's size (width 32, 3 hourglasses)."""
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


def make_psmnet_step(model, maxdisp: int, precision: str = "fp32"):
    """One training step with PSMNet's own loss on `inputs` and the model's own Adam: returns
    (loss, final map). precision: the forward pass's, as the trainer's runtime.precision (fp32
    or bf16)."""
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


def paired_ratio_of(numerator_s: list[float], denominator_s: list[float]) -> dict:
    """numerator / denominator over the alternations: each alternation's ratio, their geometric
    mean and its 95 % interval (study.statistics.log_ratio_interval; None below two)."""
    ratios = [numerator / denominator
              for numerator, denominator in zip(numerator_s, denominator_s, strict=True)]
    interval = log_ratio_interval(ratios)
    return {"per_alternation": ratios,
            "geometric_mean": statistics.geometric_mean(ratios),
            "interval_95": None if interval is None else list(interval)}


def count_step_flops(step, inputs: dict) -> int:
    """FLOPs of one training step as FlopCounterMode counts them (conv/matmul, fwd + bwd)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        step(inputs)
    return int(counter.get_total_flops())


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
    steps = {"original": make_psmnet_step(original, case.maxdisp)}
    for name in names[1:]:
        precision, checkpointing = OUR_VARIANTS[name]
        if name != "ours":
            models[name] = copy.deepcopy(ours)
        models[name].activation_checkpointing = checkpointing
        steps[name] = make_psmnet_step(models[name], case.maxdisp, precision)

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
    step = make_psmnet_step(model, case.maxdisp, precision)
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
    """measure_memory of each compared model, each in its own fresh process."""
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


# --- a training step with the project's loss (bench_training_step, bench_allocator, -----------
# --- device_check) ----------------------------------------------------------------------------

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


def paper_case(crop, batch: int, **changes) -> StepCase:
    """The paper's network (width 32, 3 hourglasses, maxdisp 192) at `crop` and `batch`."""
    case = StepCase(name=f"paper b{batch}", width=32, num_hourglasses=3, maxdisp=192,
                    crop=tuple(crop), batch=batch)
    return replace(case, **changes)


def default_case(params: dict, **changes) -> StepCase:
    """params.yaml's model and pretraining step (crop, batch, loss)."""
    model, train = params["model"], params["pretrain"]
    case = StepCase(name=f"default b{train['batch_size']}", width=model["width"],
                    num_hourglasses=model["num_hourglasses"], maxdisp=model["maxdisp"],
                    crop=tuple(train["crop"]), batch=train["batch_size"],
                    loss_variant=params["loss"]["variant"])
    return replace(case, **changes)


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


def make_training_step(model, case: StepCase, device: torch.device):
    """A function running one training step with the project's loss (`case.loss_variant`) on a
    batch, with one Adam; it returns the loss."""
    from pipeline.losses import LossConfig, stereo_loss

    loss_config = LossConfig(variant=case.loss_variant, maxdisp=case.maxdisp)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3, betas=(0.9, 0.999))
    memory_format = torch.channels_last if case.channels_last else torch.contiguous_format

    def step(batch: dict) -> float:
        left = batch["left"].contiguous(memory_format=memory_format)
        right = batch["right"].contiguous(memory_format=memory_format)
        optimizer.zero_grad(set_to_none=True)
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16,
                            enabled=case.precision == "bf16"):
            outputs = model(left, right)
        # The loss in float32, as the trainer computes it (depth = f*B/d is badly scaled in bf16).
        outputs = tuple(output.float() for output in outputs)
        total, _ = stereo_loss(outputs, batch, loss_config)
        total.backward()
        optimizer.step()
        return float(total.detach())

    return step
