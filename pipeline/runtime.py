"""Where and how code runs: the device setting (auto | cpu | cuda), the numeric precision
(fp32 | bf16 | fp16 autocast), the processes of a torchrun launch (rank, world size, the
process group), and deterministic kernels.

torchrun sets WORLD_SIZE, RANK and LOCAL_RANK; with WORLD_SIZE > 1 a job joins the process group
(NCCL on CUDA, gloo on the CPU) through `init_distributed`, each process on the GPU of its
LOCAL_RANK. Training (pipeline.engine) and the mask cache writer (pipeline.masks) share this.
"""

from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass

import torch
import torch.distributed as dist

from pipeline.errors import UserError
from pipeline.machine import cpu_flags

DEVICE_CHOICES = ("auto", "cpu", "cuda")
# fp32: no autocast. bf16 / fp16: torch.autocast's mixed precision (convolutions and matrix
# products in 16 bits, the rest and the weights in float32). fp16 needs a GradScaler in
# training and runs only on CUDA: the CPU has no fast float16 kernels (15-30x slower than fp32).
# auto: what resolve_precision picks for the device.
PRECISION_CHOICES = ("auto", "fp32", "bf16", "fp16")
# CPU instruction sets with bfloat16 arithmetic in hardware; without them oneDNN emulates bf16
# and autocast would be slower than fp32
NATIVE_BF16_FLAGS = ("avx512_bf16", "amx_bf16")
AUTOCAST_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}


def torchrun_local_rank() -> int:
    """This process's GPU index under torchrun (LOCAL_RANK), 0 when not launched by it."""
    return int(os.environ.get("LOCAL_RANK", "0"))


class DeviceError(UserError, RuntimeError):
    """A device setting this machine cannot run."""


def check_runtime_settings(device: str, precision: str) -> None:
    """ValueError naming the choices when a device or precision setting is none of
    DEVICE_CHOICES / PRECISION_CHOICES: the check a settings record makes when it is built,
    before any work. Whether this machine can run them is resolve_device's and
    check_precision's to say."""
    if device not in DEVICE_CHOICES:
        raise ValueError(f"device '{device}' is unknown; use one of {DEVICE_CHOICES}")
    if precision not in PRECISION_CHOICES:
        raise ValueError(f"precision '{precision}' is unknown; use one of {PRECISION_CHOICES}")


def resolve_device(name: str, local_rank: int | None = None) -> torch.device:
    """The torch device for a device setting: auto = CUDA when available, else the CPU.

    "cuda" without a visible GPU is a DeviceError. local_rank picks the GPU (None: this process's,
    from torchrun's LOCAL_RANK).
    """
    if name not in DEVICE_CHOICES:
        raise ValueError(f"device '{name}' is unknown; use one of {DEVICE_CHOICES}")
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        if not torch.cuda.is_available():
            raise DeviceError("device 'cuda' was asked for but no GPU is visible: use 'auto' "
                              "or 'cpu'")
        return torch.device("cuda", torchrun_local_rank() if local_rank is None else local_rank)
    return torch.device("cpu")


class PrecisionError(UserError, ValueError):
    """A precision setting that is unknown or that the device cannot run."""


def check_precision(precision: str, device: torch.device) -> None:
    """PrecisionError naming the fix when `precision` is unknown or cannot run on `device`."""
    if precision not in PRECISION_CHOICES:
        raise PrecisionError(f"precision '{precision}' is unknown; use one of {PRECISION_CHOICES}")
    if precision == "fp16" and device.type != "cuda":
        raise PrecisionError("precision 'fp16' runs on CUDA only (the CPU's float16 kernels are "
                             "15-30x slower than float32): use 'bf16' or 'fp32' on the CPU")
    if precision == "bf16" and device.type == "cuda" and not torch.cuda.is_bf16_supported():
        raise PrecisionError(f"precision 'bf16': {torch.cuda.get_device_name(device)} has no "
                             "bfloat16 support: use 'fp16' or 'fp32'")


def resolve_precision(precision: str, device: torch.device) -> str:
    """The precision a setting means on `device`: `auto` is fp16 on CUDA (autocast with loss
    scaling, the usual mixed precision there), bf16 on a CPU with bf16 in hardware (on the
    default profile no difference from fp32 was shown and training ran 1.2-1.4x faster:
    docs/PRECISION.md) and fp32 on any other CPU; other settings are checked and kept."""
    check_precision(precision, device)
    if precision != "auto":
        return precision
    if device.type == "cuda":
        return "fp16"
    return "bf16" if cpu_flags(NATIVE_BF16_FLAGS) else "fp32"


def autocast(precision: str, device: torch.device):
    """The context that runs the forward pass at `precision` on `device` (fp32: no autocast)."""
    precision = resolve_precision(precision, device)
    if precision == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=AUTOCAST_DTYPES[precision])


def needs_grad_scaler(precision: str) -> bool:
    """float16 gradients underflow without loss scaling; bfloat16 has float32's range.
    `precision`: a resolved one (resolve_precision), not auto."""
    return precision == "fp16"


def use_deterministic_algorithms() -> None:
    """Ask torch for deterministic kernels wherever it has them (a warning, not an error, where
    an op has none: on CUDA e.g. some backward passes use atomic adds).

    On the CPU the training loops are bitwise reproducible on one machine with one thread
    count; across CPU models (an Intel Xeon with AMX against an AMD EPYC) oneDNN picks other
    kernels and the last bits differ, which training amplifies (README, "Reproducibility").
    """
    # cuBLAS needs this set before its first call to be deterministic; harmless on the CPU
    os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    torch.use_deterministic_algorithms(True, warn_only=True)
    torch.backends.cudnn.benchmark = False
    torch.backends.cudnn.deterministic = True


@dataclass(frozen=True)
class DistributedContext:
    """Where this process stands: rank among world_size processes, its device."""

    rank: int = 0
    local_rank: int = 0
    world_size: int = 1
    owns_process_group: bool = False  # True when this context created the group (and ends it)

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def launched_with_torchrun() -> bool:
    """True in a process started by torchrun with more than one process."""
    return int(os.environ.get("WORLD_SIZE", "1")) > 1


# how long the machines of a multi-machine training wait for each other at the rendezvous
RENDEZVOUS_TIMEOUT_S = 600


def torchrun_command(script_args: list[str], nproc_per_node: int, nnodes: int = 1,
                     rendezvous: str = "localhost:29400", run_id: str = "lrstereo",
                     join_timeout_s: int = RENDEZVOUS_TIMEOUT_S) -> list[str]:
    """The command that runs `script_args` (a script and its arguments) under torch's own
    launcher, torchrun (torch.distributed.run), as `nproc_per_node` processes on each of
    `nnodes` machines: on one machine a standalone rendezvous; on several, every machine runs
    the same command and they meet at `rendezvous` (host:port of one of them, c10d), waiting
    `join_timeout_s` for each other before torchrun gives up."""
    if nproc_per_node < 1 or nnodes < 1:
        raise ValueError(f"nproc_per_node and nnodes must be >= 1, got {nproc_per_node} and "
                         f"{nnodes}")
    command = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node",
               str(nproc_per_node)]
    if nnodes == 1:
        command.append("--standalone")
    else:
        command += ["--nnodes", str(nnodes), "--rdzv_backend", "c10d", "--rdzv_endpoint",
                    rendezvous, "--rdzv_id", run_id, "--rdzv_conf",
                    f"join_timeout={join_timeout_s}"]
    return command + list(script_args)


def init_distributed(device: torch.device) -> DistributedContext:
    """Join the torchrun process group (if launched that way); a single-process context otherwise.

    `device` picks the backend: NCCL for CUDA, gloo for the CPU. A group the caller already
    created is used as it is (and left for the caller to destroy).
    """
    if not launched_with_torchrun():
        return DistributedContext()
    for name in ("RANK", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        if name not in os.environ:
            raise RuntimeError(
                f"WORLD_SIZE > 1 but {name} is not set: launch multi-process training with "
                "torchrun --nproc_per_node N <script>"
            )
    rank, local_rank = int(os.environ["RANK"]), int(os.environ["LOCAL_RANK"])
    world_size = int(os.environ["WORLD_SIZE"])
    owns_group = not dist.is_initialized()
    if owns_group:
        if device.type == "cuda":
            torch.cuda.set_device(local_rank)
        backend = "nccl" if device.type == "cuda" else "gloo"
        dist.init_process_group(backend=backend, rank=rank, world_size=world_size)
    return DistributedContext(rank=rank, local_rank=local_rank, world_size=world_size,
                              owns_process_group=owns_group)


def barrier(context: DistributedContext) -> None:
    if context.enabled:
        dist.barrier()


def teardown(context: DistributedContext) -> None:
    """Leave the process group if this context created it."""
    if context.enabled and context.owns_process_group and dist.is_initialized():
        dist.destroy_process_group()
