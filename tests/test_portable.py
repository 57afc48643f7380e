"""The portable mode (`runtime.portable`): a stage started without the pins starts again with
them, and the kernel libraries then run the pinned code (their own verbose logs say which); it
computes in fp32; machine records name the pins; the fingerprint check names the first op where
two fingerprints differ (this machine's against the committed one of its kind:
tests/test_pipeline_dvc.py, on its tiny project)."""

import copy
import os
import subprocess
import sys
from pathlib import Path

import yaml
from stage_scripts import stage_module

from pipeline.machine import machine_description, machine_label
from pipeline.portable import PORTABLE_PINS

PROJECT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(PROJECT / "scripts"))
import fingerprint

# a stage's start (load params, pin) and then the kernels a training step calls: a convolution
# (oneDNN) and a matrix product (MKL)
STAGE_START = """
import sys
sys.path.insert(0, {stages!r})
from stage_params import load_params, pin_kernels
pin_kernels(load_params({params!r}))
import torch  # after the pins, as a stage imports it
print("capability", torch.backends.cpu.get_cpu_capability())
torch.nn.functional.conv2d(torch.randn(2, 8, 16, 16), torch.randn(8, 8, 3, 3))
torch.randn(64, 64) @ torch.randn(64, 64)
from pipeline.machine import kind_name, machine_description, machine_label
print("label", machine_label(machine_description()))
"""


def unpinned_environment() -> dict:
    env = {name: value for name, value in os.environ.items() if name not in PORTABLE_PINS}
    return dict(env, ONEDNN_VERBOSE="1", MKL_VERBOSE="1")


def start_stage(tmp_path: Path, portable: bool) -> str:
    params = yaml.safe_load((PROJECT / "params.yaml").read_text())
    params["runtime"]["portable"] = portable
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    script = tmp_path / "stage.py"
    script.write_text(STAGE_START.format(stages=str(PROJECT / "stages"),
                                         params=str(tmp_path / "params.yaml")))
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, check=False,
                          env=unpinned_environment(), cwd=tmp_path, timeout=300)
    assert done.returncode == 0, done.stderr
    return done.stdout + done.stderr


def test_a_stage_without_the_pins_starts_again_and_runs_the_pinned_kernels(tmp_path):
    log = start_stage(tmp_path, portable=True)
    assert log.count("runtime.portable: pinning") == 1  # once: the new process has them
    assert "capability AVX2" in log
    assert "isa:Intel AVX2" in log and "exec,cpu,convolution" in log  # oneDNN, capped
    assert "SGEMM" in log and "CNR:COMPATIBLE" in log  # MKL's one branch for every x86 CPU
    assert "portable kernels" in log.split("label", 1)[1]


def test_without_the_portable_mode_nothing_is_pinned(tmp_path):
    log = start_stage(tmp_path, portable=False)
    assert "runtime.portable: pinning" not in log
    assert "CNR:COMPATIBLE" not in log
    assert "portable kernels" not in log.split("label", 1)[1]


def test_the_portable_mode_computes_in_fp32():
    stage_params = stage_module("stage_params")
    params = yaml.safe_load((PROJECT / "params.yaml").read_text())
    params["runtime"].update(portable=True, precision="auto")
    assert stage_params.runtime_settings(params).precision == "fp32"
    params["runtime"].update(portable=False, precision="bf16")  # refused with portable: test_params
    assert stage_params.runtime_settings(params).precision == "bf16"


def test_a_machine_record_names_the_pins_in_force():
    record = machine_description()
    assert set(record["kernel_pins"]) <= {*PORTABLE_PINS, "OMP_NUM_THREADS"}
    pinned = {**record, "kernel_pins": dict(PORTABLE_PINS)}
    assert machine_label(pinned).endswith("portable kernels")
    assert not machine_label({**record, "kernel_pins": {}}).endswith("portable kernels")


def test_the_comparison_names_the_first_op_that_differs():
    params = yaml.safe_load((PROJECT / "params.yaml").read_text())
    params["pretrain"].update(crop=[32, 64], batch_size=2)  # the same check, on a small step
    mine = {"pipeline": {"detector: models/detector/model.pt": "a", "pretrain: m.pt": "b"},
            "step": fingerprint.step_fingerprint(params)}
    assert fingerprint.compare(mine, copy.deepcopy(mine)) == []
    theirs = copy.deepcopy(mine)
    name = theirs["step"]["backward"][5][0]
    theirs["step"]["backward"][5][1] = "0" * 16
    theirs["pipeline"]["pretrain: m.pt"] = "c"
    differences = fingerprint.compare(mine, theirs)
    assert differences == ["pipeline: 1 of 2 outputs differ, first pretrain: m.pt",
                           f"step backward: first difference at entry 5: {name}"]
    # the step repeats in one process: the forward entries name the leaf modules in order
    again = fingerprint.step_fingerprint(params)
    assert again == mine["step"]
    assert again["forward"][0][0] == "feature_extraction.firstconv.0.0"
