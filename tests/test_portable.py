"""The portable mode (`runtime.portable`): a stage started without the pins starts again with
them before it imports torch or numpy, and the kernel libraries then run the pinned code (their
own verbose logs say which); it computes in fp32; machine records name the pins; the
fingerprint check names the first op where two fingerprints differ (this machine's against the
committed one of its kind: tests/test_pipeline_dvc.py, on its tiny project)."""

import ast
import copy
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from stage_scripts import stage_module

from pipeline.machine import machine_description, machine_label
from pipeline.portable import PORTABLE_PINS

PROJECT = Path(__file__).resolve().parents[1]
# what a stage script may import before it asks for the pins: none of these loads torch or numpy
ALLOWED_FIRST = {*sys.stdlib_module_names, "portable_start"}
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


@pytest.mark.parametrize("portable", [True, False])
def test_a_stage_script_starts_again_before_it_imports_torch_or_numpy(tmp_path, portable):
    """stages/portable_start.py: the restart comes before the stage's imports, so they are paid
    once (-X importtime logs each import on stderr, in order with the pinning line)."""
    params = yaml.safe_load((PROJECT / "params.yaml").read_text())
    params["runtime"]["portable"] = portable
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    # the stage fails later (this folder has no data): only its start is looked at
    done = subprocess.run([sys.executable, "-X", "importtime", str(PROJECT / "stages/stats.py")],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          check=False, env=unpinned_environment(), cwd=tmp_path, timeout=300)
    heavy = re.compile(r"\|\s+(torch|numpy)$", re.MULTILINE)
    assert heavy.search(done.stdout), done.stdout[-2000:]  # the stage does import them
    if portable:
        before, pinning, _ = done.stdout.partition("runtime.portable: pinning")
        assert pinning and not heavy.search(before), before[-2000:]
        assert done.stdout.count("runtime.portable: pinning") == 1
    else:
        assert "runtime.portable: pinning" not in done.stdout


def stage_scripts() -> set[Path]:
    """The scripts dvc.yaml's stages run (`python stages/<name>.py ...`)."""
    dvc_yaml = yaml.safe_load((PROJECT / "dvc.yaml").read_text())
    commands = [stage.get("do", stage)["cmd"] for stage in dvc_yaml["stages"].values()]
    return {PROJECT / command.split()[1] for command in commands}


def test_every_stage_script_asks_for_the_pins_before_any_import_but_the_standard_library():
    """What the run above shows for stats.py, read off every stage script's source: the call
    comes before the first import of the project, the stage helpers or a third-party package."""
    for script in sorted(stage_scripts()):
        body = ast.parse(script.read_text()).body
        call = next((i for i, node in enumerate(body) if isinstance(node, ast.Expr)
                     and isinstance(node.value, ast.Call)
                     and getattr(node.value.func, "id", "") == "start_pinned_if_portable"), None)
        assert call is not None, f"{script.name} never calls start_pinned_if_portable"
        for node in body[:call]:
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                modules = ([alias.name for alias in node.names] if isinstance(node, ast.Import)
                           else [node.module or ""])
                assert all(name.split(".")[0] in ALLOWED_FIRST for name in modules), \
                    f"{script.name} imports {modules} before it asks for the pins"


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
