"""bench/device_check.py, the prepared GPU check, runs every section in its --cpu-smoke mode.

On a machine without a GPU this is all that can be tested of it: each section's code path at
tiny sizes on the CPU (gloo instead of NCCL, the CPU at 2 threads against 1 instead of CUDA for the
parity), so that the one run on a GPU machine does not fail on a typo.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from original_psmnet import ORIGINAL_CODE, ORIGINAL_MAP_TOLERANCE_PX

PROJECT = Path(__file__).resolve().parents[1]
SCRIPT = PROJECT / "bench" / "device_check.py"


def test_cpu_smoke_runs_every_section_and_records_the_machine(tmp_path):
    out = tmp_path / "x.json"
    command = [sys.executable, str(SCRIPT), "--cpu-smoke", "--output", str(out),
               "--work", str(tmp_path / "work")]
    result = subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=PROJECT,
                            check=False)
    assert out.is_file(), result.stdout[-3000:] + result.stderr[-3000:]
    report = json.loads(out.read_text())
    sections = report["sections"]
    assert list(sections) == ["amp", "vs_original", "ddp", "masks", "parity"]
    expected = {name: "ok" for name in sections}
    if not ORIGINAL_CODE.is_dir():  # the original network code lives next to the repository
        expected["vs_original"] = "skipped"
    statuses = {name: entry["status"] for name, entry in sections.items()}
    assert statuses == expected, {name: entry.get("error") for name, entry in sections.items()}
    assert result.returncode == (0 if expected["vs_original"] == "ok" else 1), result.stderr[-3000:]

    machine = report["machine"]
    assert report["mode"] == "cpu-smoke" and machine["device"] == "cpu"
    assert machine["cpu_model"] and machine["torch"] and machine["torch_threads"] >= 1
    assert "cpu_flags" in machine

    amp = sections["amp"]["cases"]
    assert {case["precision"] for case in amp} == {"fp32", "fp16", "bf16"}
    # the smoke's sizes avoid the shapes whose bf16 kernels are known to be wrong on some CPUs
    assert sections["amp"]["bf16_kernel_failures"] == []
    assert all(case["loss_finite"] for case in amp)
    if statuses["vs_original"] == "ok":
        case = sections["vs_original"]["cases"][0]
        assert case["weights"]["identical_after_load"]
        # identical weights and inputs: the first step computes the same map, to the layout's
        # summation order
        difference = case["first_step"]["final_map_max_abs_difference_px"]
        assert difference < ORIGINAL_MAP_TOLERANCE_PX
        assert all(memory["peak_memory_mb"] > 0 for memory in case["peak_memory"].values())
    ddp = sections["ddp"]
    assert ddp["helper"]["returncode"] == 0 and ddp["worker"]["result"]["ok"]
    assert sections["masks"]["images"] == 2 and sections["masks"]["images_per_s"] > 0
    parity = sections["parity"]["comparisons"]["cpu_2_threads"]
    assert parity["max_abs_difference_px"] < 0.1
