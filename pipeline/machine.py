"""What a figure was measured on: the CPU, its instruction sets, torch and its threads, the GPU.

Recorded next to every benchmark result (bench/) and every experiment of the ablation study
(study/), so that a time can be read against the machine that took it.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

import torch

# the instruction sets fp32 and bf16 speed hinge on (AVX-512 BF16 and AMX: bf16 in hardware)
SPEED_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (the platform's processor string elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def cpu_flags(wanted=SPEED_FLAGS) -> list[str]:
    """Which of the `wanted` instruction-set flags /proc/cpuinfo lists, in `wanted`'s order."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return []
    flags = set()
    for line in text.splitlines():
        if line.startswith("flags"):
            flags.update(line.split(":", 1)[1].split())
            break
    return [flag for flag in wanted if flag in flags]


def machine_description(device: torch.device | str = "cpu") -> dict:
    """The machine as a JSON-ready dict: platform, Python, torch, CPU model, core count, speed
    flags, torch's threads, the device computed on and, on CUDA, the GPU's name."""
    device = torch.device(device)
    info = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpu_flags": cpu_flags(),
        "torch_threads": torch.get_num_threads(),
        "device": str(device),
    }
    if device.type == "cuda":
        info["gpu"] = torch.cuda.get_device_name(device)
    return info


def machine_label(info: dict) -> str:
    """One line naming a machine_description(): the GPU, or the CPU and its cores; torch."""
    where = info.get("gpu") or f"{info['cpu_model']}, {info['cpu_count']} cores"
    return f"{where}, torch {info['torch']}, {info['torch_threads']} threads"
