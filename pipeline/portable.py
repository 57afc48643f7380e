"""The portable mode (`runtime.portable`): every kernel library that picks its code by CPU pinned
to one path that all the x86 kinds of machine seen here run, so that a stage's bits do not
depend on which of them it ran on.

What dispatches by CPU in a training step, a detector step and an evaluation (read off the
libraries' own logs: ONEDNN_VERBOSE=1, MKL_VERBOSE=1, torch.profiler; `bench/bench_portable.py`
prints them again):

- oneDNN runs every Conv2d, Conv3d and ConvTranspose3d, forward and backward, in fp32 too
  (jit:avx2, jit_1x1:avx2, brg_conv_fwd/bwd:avx2, x64:gemm:jit, brg_deconv), each with
  reorders between torch's layout and its blocked ones: ONEDNN_MAX_CPU_ISA caps its JIT at AVX2.
- MKL runs matmul, bmm and linear (SGEMM, SGEMV). On an AMD CPU MKL ignores its AVX2 branch
  (MKL_VERBOSE says CNR:AUTO for MKL_CBWR=AVX2), so an Intel and an AMD CPU would run different
  code under the AVX2 pin; COMPATIBLE is the one branch MKL runs alike on every x86 CPU.
- ATen's own vectorised kernels (softmax, batch norm, upsampling, elementwise, reductions) are
  built per instruction set and picked at start: ATEN_CPU_CAPABILITY.
- numpy (the renderer, the masks' controls, metrics) dispatches its SIMD loops by CPU too:
  NPY_DISABLE_CPU_FEATURES drops what goes beyond AVX2 (X86_V3). OpenCV does as well, but every
  call of it here is exact in integers (channel swaps, PNG, a uint8 dilation, a colour look-up
  table, SGBM), so it needs no pin (and its OPENCV_CPU_DISABLE warns on every CPU without the
  features it names).
- Reductions split work by thread count: OMP_NUM_THREADS is 2 (the cores of every machine here)
  where the environment does not set it.

Each library reads its variable once, when it loads, so the pins must be in the environment
before the process imports torch or numpy: `restart_with_pins()` starts the same command again
with them (os.execve: the same process id, so whoever started it sees nothing), and torchrun's
workers and DataLoader workers inherit them. This module imports neither, for that reason.

What no variable pins: oneDNN and MKL choose blockings from the cache sizes the CPU reports;
whether that changes any bits is what the committed fingerprints of each kind tell
(`scripts/fingerprint.py`, docs/REPRODUCIBILITY.md).
"""

from __future__ import annotations

import os
import sys

# variable -> value; each fixes one library's choice of code (see the module's doc)
PORTABLE_PINS = {
    "ATEN_CPU_CAPABILITY": "avx2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "MKL_CBWR": "COMPATIBLE",
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
}
# set only where the environment leaves it unset: the user's thread count wins (and is recorded)
PORTABLE_DEFAULTS = {"OMP_NUM_THREADS": "2"}


def pins_in_force() -> dict[str, str]:
    """The pins of the portable mode this process's environment holds (variable -> value), and
    its thread count (OMP_NUM_THREADS) where one is set."""
    held = {name: value for name, value in PORTABLE_PINS.items()
            if os.environ.get(name) == value}
    if os.environ.get("OMP_NUM_THREADS"):
        held["OMP_NUM_THREADS"] = os.environ["OMP_NUM_THREADS"]
    return held


def kernel_pins(portable: bool) -> dict[str, str]:
    """The pins a process of `runtime.portable: <portable>` runs with, started from this
    process's environment (its thread count as pinned_environment sets it)."""
    if not portable:
        return {name: os.environ[name] for name in PORTABLE_DEFAULTS if os.environ.get(name)}
    pinned = pinned_environment()
    return {name: pinned[name] for name in (*PORTABLE_PINS, *PORTABLE_DEFAULTS)}


def portable_pins_held(pins: dict[str, str]) -> bool:
    """Whether `pins` (variable -> value, e.g. a machine record's) hold every portable pin."""
    return all(pins.get(name) == value for name, value in PORTABLE_PINS.items())


def portable_in_force() -> bool:
    """Whether every pin of PORTABLE_PINS holds in this process's environment."""
    return portable_pins_held(dict(os.environ))


def pinned_environment(environment: dict | None = None) -> dict[str, str]:
    """`environment` (default: this process's) with the portable mode's pins and defaults."""
    pinned = dict(os.environ if environment is None else environment)
    pinned.update(PORTABLE_PINS)
    for name, value in PORTABLE_DEFAULTS.items():
        pinned.setdefault(name, value)
    return pinned


def restart_with_pins(reason: str) -> None:
    """Run this process's command again with the pins in its environment (does not return).

    Called where a stage finds `runtime.portable` on and the pins absent; the pinned process
    finds them and goes on. `reason` is printed first (which setting asked for it)."""
    print(f"{reason}: pinning {' '.join(f'{k}={v}' for k, v in PORTABLE_PINS.items())} "
          "(the process starts again with them)", flush=True)
    sys.stderr.flush()
    os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], pinned_environment())
