"""Is bf16 autocast safe for a training's layers on this CPU? The check a training runs first.

On an AMD EPYC with avx512_bf16 (family 26, torch 2.14.1) oneDNN's bf16 weight gradient of a
3x3x3 Conv3d whose input has depth 2 (PSMNet's deepest hourglass volume at maxdisp 32) returns
values it never computed: up to 1e38, inf or NaN, different on every call; so does the 3x3
stride-2 Conv2d of a 1x1 input, and the strided 1x1 Conv2d on few channels crashes the process.
Trained through, such a kernel gives other weights on every run and NaN losses
(docs/REPRODUCIBILITY.md). Which shapes a CPU gets wrong is not known in advance, so a training
that is to run bf16 on the CPU first checks its own calls at their own shapes:

1. `kernel_cases`: one forward pass of the model (no gradient, under bf16 autocast) records
   each convolution and linear call it makes (torch.nn.functional's, as run: a module that
   reshapes its input first is seen as it calls), once per distinct case;
2. `failing_cases`: each case, with random weights and inputs, runs forward + backward twice
   under bf16 autocast and once in float32, in a child process (a faulty kernel may write out
   of bounds or crash). A case passes when both bf16 runs give bitwise the same output, weight
   gradient and input gradient, all finite, each within TOLERANCE (relative L2) of float32's;
3. `checked_precision`: `auto` falls back to fp32 with one line naming the first failing call;
   an explicit `bf16` is refused (PrecisionError) with the same reason.

CUDA is not checked (its mixed precision is fp16 with loss scaling; nothing of the kind was
seen there). Inference (evaluation, prediction, the masks) runs forward passes only, which
were right on every shape tried, and is not checked.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch.overrides import TorchFunctionMode

from pipeline.runtime import PrecisionError

# bf16 keeps 8 bits of mantissa: one call's output and gradients stay within about 1 % of
# float32's; a garbage gradient is off by 80 % or more (or not finite)
TOLERANCE = 0.05
# the calls checked, with the names of their arguments after input and weight in order: every
# convolution and matrix product the networks here train with
CHECKED_CALLS = {
    "conv2d": ("bias", "stride", "padding", "dilation", "groups"),
    "conv3d": ("bias", "stride", "padding", "dilation", "groups"),
    "conv_transpose2d": ("bias", "stride", "padding", "output_padding", "groups", "dilation"),
    "conv_transpose3d": ("bias", "stride", "padding", "output_padding", "groups", "dilation"),
    "linear": ("bias",),
}
CHECK_SECONDS = 600


@dataclass(frozen=True)
class KernelCase:
    """One call as the check replays it: the function of torch.nn.functional, its input's and
    weight's shapes and the input's layout, whether it has a bias, its other arguments."""

    function: str                # a key of CHECKED_CALLS
    input_shape: tuple[int, ...]
    weight_shape: tuple[int, ...]
    channels_last: bool          # the input in channels-last layout (as the networks run it)
    bias: bool
    options: tuple               # (name, value) pairs: stride, padding, ...

    def describe(self) -> str:
        shape = "x".join(map(str, self.input_shape))
        weight = "x".join(map(str, self.weight_shape))
        # the settings that are not the functional's defaults
        shown = [(name, value) for name, value in self.options
                 if not (name in ("dilation", "groups") and set(_plain_tuple(value)) == {1})
                 and not (name == "output_padding" and set(_plain_tuple(value)) == {0})]
        options = ", ".join(f"{name} {value}" for name, value in shown)
        return f"{self.function} of a {shape} input, weight {weight}" + (f", {options}" if options else "")


def _plain(value):
    """A call argument as JSON-ready plain values (tuples of ints stay tuples)."""
    return tuple(value) if isinstance(value, (list, tuple, torch.Size)) else value


def _plain_tuple(value) -> tuple:
    return tuple(value) if isinstance(value, tuple) else (value,)


def _is_channels_last(tensor: torch.Tensor) -> bool:
    layout = {4: torch.channels_last, 5: torch.channels_last_3d}.get(tensor.dim())
    return (layout is not None and tensor.is_contiguous(memory_format=layout)
            and not tensor.is_contiguous())


class _Recorder(TorchFunctionMode):
    """Records every checked call made under it, once per distinct case."""

    def __init__(self):
        super().__init__()
        self.cases: dict[KernelCase, None] = {}

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        name = getattr(func, "__name__", None)
        if name in CHECKED_CALLS and len(args) >= 2 and torch.is_tensor(args[0]):
            given = dict(zip(CHECKED_CALLS[name], args[2:])) | kwargs
            bias = given.pop("bias", None)
            options = tuple((key, _plain(given[key])) for key in CHECKED_CALLS[name][1:]
                            if key in given)
            case = KernelCase(name, tuple(args[0].shape), tuple(args[1].shape),
                              _is_channels_last(args[0]), bias is not None, options)
            self.cases.setdefault(case, None)
        return func(*args, **kwargs)


def kernel_cases(run_forward: Callable[[], object]) -> list[KernelCase]:
    """The distinct convolution and linear calls that `run_forward()` (a forward pass) makes,
    in the order first made, run under bf16 autocast on the CPU without gradients. The global
    RNG state is put back afterwards, so a training's random draws are unchanged."""
    recorder = _Recorder()
    with torch.random.fork_rng(devices=[]), torch.no_grad(), \
            torch.autocast("cpu", dtype=torch.bfloat16), recorder:
        run_forward()
    return list(recorder.cases)


def _relative_error(value: torch.Tensor, reference: torch.Tensor) -> float:
    return float((value.float() - reference).norm() / reference.norm().clamp_min(1e-30))


def check_case(case: KernelCase, seed: int = 0) -> str | None:
    """None when `case` passes (see the module's doc), else what went wrong."""
    generator = torch.Generator().manual_seed(seed)
    source = torch.randn(case.input_shape, generator=generator)
    if case.channels_last:
        source = source.contiguous(memory_format=torch.channels_last if source.dim() == 4
                                   else torch.channels_last_3d)
    weight = torch.randn(case.weight_shape, generator=generator) * 0.1
    bias_size = case.weight_shape[1] * dict(case.options).get("groups", 1) \
        if case.function.startswith("conv_transpose") else case.weight_shape[0]
    bias = torch.randn(bias_size, generator=generator) if case.bias else None
    function = getattr(F, case.function)

    def forward_backward(bf16: bool) -> dict[str, torch.Tensor]:
        inputs = source.clone().requires_grad_(True)
        weights = weight.clone().requires_grad_(True)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            output = function(inputs, weights, bias, **dict(case.options))
        upstream = torch.randn(output.shape, generator=torch.Generator().manual_seed(seed + 1))
        (output.float() * upstream).sum().backward()
        return {"output": output.detach().float(), "weight gradient": weights.grad,
                "input gradient": inputs.grad}

    first, second, reference = forward_backward(True), forward_backward(True), forward_backward(False)
    for name, value in first.items():
        if not (torch.isfinite(value).all() and torch.isfinite(second[name]).all()):
            return f"bf16 {name} not finite"
        if not torch.equal(value, second[name]):
            return f"bf16 {name} differs between two identical calls"
        error = _relative_error(value, reference[name])
        if not error <= TOLERANCE:
            return f"bf16 {name} {error:.0%} away from float32's"
    return None


def failing_cases(cases: list[KernelCase]) -> list[tuple[KernelCase, str]]:
    """(case, what went wrong) for each of `cases` that fails check_case, checked in a child
    process with this process's torch thread count (oneDNN picks kernels by it). A child that
    dies (a crashing kernel) fails every case, with its exit status as the reason."""
    if not cases:
        return []
    request = {"threads": torch.get_num_threads(), "cases": [asdict(case) for case in cases]}
    done = subprocess.run([sys.executable, "-m", "pipeline.precision_check"],
                          input=json.dumps(request), capture_output=True, text=True,
                          timeout=CHECK_SECONDS, check=False)
    if done.returncode != 0:
        why = (f"the check's process died with signal {-done.returncode}" if done.returncode < 0
               else f"the check's process failed: {done.stderr.strip().splitlines()[-1:]}")
        return [(case, why) for case in cases]
    verdicts = json.loads(done.stdout)
    return [(case, verdict) for case, verdict in zip(cases, verdicts) if verdict is not None]


def checked_precision(setting: str, precision: str, device: torch.device,
                      cases: Callable[[], list[KernelCase]], what: str) -> str:
    """The precision `what` (e.g. "training") runs at: `precision` (the resolved `setting`)
    unless it is bf16 on the CPU and a layer case fails; then fp32 for `auto` (with one line
    saying why) and a PrecisionError for an explicit bf16. `cases` is called only when checked."""
    if precision != "bf16" or device.type != "cpu":
        return precision
    checked = cases()
    failed = failing_cases(checked)
    if not failed:
        return precision
    case, why = failed[0]
    reason = (f"bf16 autocast fails on this CPU for {len(failed)} of the {len(checked)} "
              f"convolution shapes of this {what} (first: {case.describe()}: {why})")
    if setting == "auto":
        print(f"precision auto: {reason}; running in fp32", flush=True)
        return "fp32"
    raise PrecisionError(f"precision 'bf16': {reason}: use precision 'auto' or 'fp32' here")


def _main() -> int:
    """The child process of failing_cases: cases as JSON on stdin, verdicts on stdout."""
    request = json.load(sys.stdin)
    torch.set_num_threads(request["threads"])
    verdicts = []
    for raw in request["cases"]:
        options = tuple((name, _plain(value)) for name, value in raw["options"])
        case = KernelCase(raw["function"], tuple(raw["input_shape"]), tuple(raw["weight_shape"]),
                          raw["channels_last"], raw["bias"], options)
        verdicts.append(check_case(case))
    json.dump(verdicts, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(_main())
