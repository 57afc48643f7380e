"""What a figure was measured on: the CPU, its instruction sets, torch and its threads, the GPU.

Recorded next to every benchmark result (bench/) and every experiment of the ablation study
(study/), so that a time can be read against the machine that took it.
"""

from __future__ import annotations

import functools
import os
import platform
from pathlib import Path

import torch

from pipeline.portable import pins_in_force, portable_pins_held

# the instruction sets fp32 and bf16 speed hinge on (AVX-512 BF16 and AMX: bf16 in hardware)
SPEED_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")
# the widest of them names a CPU's class (with its model name): the kinds of machine seen here
# are AVX2-only AMD EPYCs, AVX-512 AMD EPYCs with bf16 and Intel Xeons with AMX
VECTOR_LEVELS = ("amx_tile", "avx512_bf16", "avx512f", "avx2")
# the class of every run in the portable mode, whichever CPU ran it (pipeline.portable)
PORTABLE_CLASS = "portable mode, fp32"


@functools.cache
def _cpuinfo() -> dict[str, str]:
    """The fields of /proc/cpuinfo's first CPU, read once ({} where there is no such file)."""
    fields: dict[str, str] = {}
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return fields
    for line in text.splitlines():
        key, separator, value = line.partition(":")
        if separator:
            fields.setdefault(key.strip(), value.strip())
    return fields


def cpuinfo_field(name: str) -> str | None:
    """The first value of a field of /proc/cpuinfo (None where there is no such file or field)."""
    return _cpuinfo().get(name)


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (the platform's processor string elsewhere)."""
    return cpuinfo_field("model name") or platform.processor() or "unknown"


def cpu_generation() -> str | None:
    """The CPU's family and model numbers, e.g. 'family 25 model 17': virtual machines may name
    every AMD EPYC just "AMD EPYC", and its generations differ threefold in speed."""
    family, model = cpuinfo_field("cpu family"), cpuinfo_field("model")
    return f"family {family} model {model}" if family and model else None


def cpu_flags(wanted=SPEED_FLAGS) -> list[str]:
    """Which of the `wanted` instruction-set flags /proc/cpuinfo lists, in `wanted`'s order."""
    flags = set((cpuinfo_field("flags") or "").split())
    return [flag for flag in wanted if flag in flags]


def machine_description(device: torch.device | str = "cpu") -> dict:
    """The machine as a JSON-ready dict: platform, Python, torch, CPU model and generation, core
    count, speed flags, torch's threads, the kernel pins in force, the device computed on and,
    on CUDA, the GPU's name."""
    device = torch.device(device)
    info = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "cpu_model": cpu_model(),
        "cpu_generation": cpu_generation(),
        "cpu_count": os.cpu_count(),
        "cpu_flags": cpu_flags(),
        "torch_threads": torch.get_num_threads(),
        # the portable mode's pins this process runs with (pipeline.portable), {} for none
        "kernel_pins": pins_in_force(),
        "device": str(device),
    }
    if device.type == "cuda":
        info["gpu"] = torch.cuda.get_device_name(device)
    return info


def machine_label(info: dict) -> str:
    """One line naming a machine_description(): the GPU, or the CPU and its cores; torch."""
    cpu = info["cpu_model"]
    if info.get("cpu_generation"):  # records older than the field lack it
        cpu += f" ({info['cpu_generation']})"
    where = info.get("gpu") or f"{cpu}, {info['cpu_count']} cores"
    portable = ", portable kernels" if portable_pins_held(info.get("kernel_pins", {})) else ""
    return f"{where}, torch {info['torch']}, {info['torch_threads']} threads{portable}"


def vector_level(info: dict) -> str:
    """The widest vector extension a machine_description() lists ('baseline' for none)."""
    return next((flag for flag in VECTOR_LEVELS if flag in info.get("cpu_flags", [])), "baseline")


def kind_name(info: dict) -> str:
    """A file name for a machine_description()'s CPU kind: model name, family/model, widest
    vector extension ('amd-epyc-family-25-model-1-avx2'), for records kept per kind."""
    words = f"{info['cpu_model']} {info.get('cpu_generation') or ''} {vector_level(info)}".lower()
    return "-".join("".join(c if c.isalnum() else " " for c in words).split())


def compute_class(info: dict | None, precision: str | None) -> str | None:
    """What a run's numbers are comparable across: the portable mode in fp32 on any CPU, else
    one CPU class (model name and widest vector extension) in one precision. None where the
    record names no machine or precision: such a run is comparable with nothing."""
    if info is None or precision is None:
        return None
    if precision == "fp32" and portable_pins_held(info.get("kernel_pins", {})):
        return PORTABLE_CLASS
    return f"{info['cpu_model']} ({vector_level(info)}), {precision}"
