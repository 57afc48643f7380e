"""The bf16 check a training runs before using bf16 on the CPU (pipeline.precision_check): the
kernel fault it guards against, reproduced with plain torch where this CPU has it; what the
check records and refuses; and a training at `auto` that is repeatable and finite whatever the
CPU, because a failing case sends it to fp32."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import pytest
import torch
from engine_train_helper import TINY_LOSS, TINY_MODEL, TINY_TRAIN

from pipeline.datasets import make_reader
from pipeline.datasets.synthetic import SynthConfig, render_dataset
from pipeline.datasets.training import StereoTrainingDataset
from pipeline.engine.trainer import _kernel_cases, train
from pipeline.models import read_state_dict
from pipeline.models.feature_extraction import SubsampledPointwiseConv2d
from pipeline.precision_check import KernelCase, checked_precision, failing_cases, kernel_cases
from pipeline.runtime import PrecisionError

# The call of TINY_MODEL's deepest hourglass volume (maxdisp 32: depth 32 / 4 / 4 = 2): the
# shape whose bf16 weight gradient is garbage on the AMD EPYC with avx512_bf16
DEPTH_TWO = KernelCase("conv3d", (2, 16, 2, 2, 4), (16, 16, 3, 3, 3), True, False,
                       (("stride", (1, 1, 1)), ("padding", (1, 1, 1)), ("dilation", (1, 1, 1)),
                        ("groups", 1)))
# the same convolution on a volume of depth 8, right on every CPU seen
DEPTH_EIGHT = replace(DEPTH_TWO, input_shape=(2, 16, 8, 2, 4))
# a call no CPU can run (3 input channels against a weight for 4): the child process fails
IMPOSSIBLE = KernelCase("conv2d", (1, 3, 8, 8), (4, 4, 3, 3), False, False, ())

# plain torch, no pipeline code: the faulting call, twice under bf16 autocast and in fp32
REPRODUCTION = """
import json, torch
torch.set_num_threads(2)
torch.manual_seed(0)
weight = torch.randn(16, 16, 3, 3, 3) * 0.1
source = torch.randn(2, 16, 2, 2, 4).contiguous(memory_format=torch.channels_last_3d)
grads = []
for bf16 in (True, True, False):
    w = weight.clone().requires_grad_(True)
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        out = torch.nn.functional.conv3d(source, w, padding=1)
    out.float().sum().backward()
    grads.append(w.grad)
repeat = (grads[0] - grads[1]).abs().max().item()
error = ((grads[0] - grads[2]).norm() / grads[2].norm()).item()
print(json.dumps({"faulty": not (repeat == 0 and error < 0.05), "repeat": repeat, "error": error}))
"""


@pytest.fixture(scope="module")
def fault() -> dict:
    """Whether this CPU gets the depth-2 Conv3d's bf16 weight gradient wrong (plain torch)."""
    done = subprocess.run([sys.executable, "-c", REPRODUCTION], capture_output=True, text=True,
                          timeout=300, check=False)
    return {"faulty": True, "crashed": done.returncode} if done.returncode else json.loads(done.stdout)


def test_the_check_flags_the_depth_two_convolution_exactly_where_plain_torch_shows_the_fault(
        fault):
    flagged = failing_cases([DEPTH_TWO])
    assert bool(flagged) == fault["faulty"], (fault, flagged)
    if flagged:
        assert "bf16" in flagged[0][1] or "died" in flagged[0][1]


def test_a_healthy_shape_passes_and_a_dead_child_fails_every_case():
    assert failing_cases([DEPTH_EIGHT]) == []
    failed = failing_cases([DEPTH_EIGHT, IMPOSSIBLE])
    assert [case for case, _ in failed] == [DEPTH_EIGHT, IMPOSSIBLE]
    assert all("the check's process failed" in why for _, why in failed)


def test_auto_falls_back_to_fp32_saying_why_and_explicit_bf16_is_refused(capsys):
    cpu = torch.device("cpu")
    precision = checked_precision("auto", "bf16", cpu, lambda: [IMPOSSIBLE], "training")
    assert precision == "fp32"
    line = capsys.readouterr().out.strip()
    assert line.startswith("precision auto: bf16 autocast fails on this CPU for 1 of the 1")
    assert "conv2d of a 1x3x8x8 input" in line and line.endswith("running in fp32")
    with pytest.raises(PrecisionError, match="precision 'bf16': .* use precision 'auto' or 'fp32'"):
        checked_precision("bf16", "bf16", cpu, lambda: [IMPOSSIBLE], "training")
    # fp32, and any precision on CUDA, is not checked: the cases are never asked for
    assert checked_precision("fp32", "fp32", cpu, lambda: 1 / 0, "training") == "fp32"
    assert checked_precision("auto", "fp16", torch.device("cuda"), lambda: 1 / 0, "x") == "fp16"


def test_cases_are_the_calls_as_run_and_leave_the_random_state_alone():
    layer = SubsampledPointwiseConv2d(8, 16, stride=2)
    image = torch.randn(2, 8, 16, 32)
    state = torch.get_rng_state()
    cases = kernel_cases(lambda: layer(image))
    assert torch.equal(torch.get_rng_state(), state)
    # the module is a strided 1x1 Conv2d but calls the stride-1 form on every other pixel
    assert [(case.function, case.input_shape, dict(case.options).get("stride"))
            for case in cases] == [("conv2d", (2, 8, 8, 16), None)]
    # the tiny engine model meets the depth-2 volume at its deepest hourglass level
    assert DEPTH_TWO.input_shape in [case.input_shape for case in
                                     _kernel_cases(TINY_MODEL, 2, TINY_TRAIN.crop)]


# --- training at each precision: repeatable and finite ----------------------------------------

@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    render_dataset(root, SynthConfig(num_images=4, seed=1, height=48, width=128), progress=False)
    return root


def train_twice(data_root, tmp_path, model_config, precision):
    results = []
    for name in ("first", "second"):
        dataset = StereoTrainingDataset(make_reader("kitti2015", data_root),
                                        crop_size=TINY_TRAIN.crop, seed=TINY_TRAIN.seed,
                                        use_dataset_foreground=True)
        loss = replace(TINY_LOSS, maxdisp=model_config.maxdisp)
        results.append(train(model_config, replace(TINY_TRAIN, precision=precision), loss,
                             dataset, tmp_path / name))
    return results


def assert_same_finite_weights(first, second):
    one, two = read_state_dict(first.model_path), read_state_dict(second.model_path)
    assert all(torch.equal(one[key], two[key]) for key in one)
    assert all(torch.isfinite(value).all() for value in one.values() if value.is_floating_point())


def test_auto_trains_the_faulting_shapes_repeatably_in_fp32_where_bf16_would_fault(
        data_root, tmp_path, fault, capsys):
    first, second = train_twice(data_root, tmp_path, TINY_MODEL, "auto")
    assert_same_finite_weights(first, second)
    if fault["faulty"]:
        assert first.precision == second.precision == "fp32"
        assert "running in fp32" in capsys.readouterr().out
    else:
        assert first.precision in ("fp32", "bf16")


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_training_repeats_bit_for_bit_at_each_precision(data_root, tmp_path, precision):
    """README's claim per precision: fp32 everywhere; bf16 where the check lets it run (maxdisp
    64: no depth-2 volume)."""
    model = replace(TINY_MODEL, maxdisp=64)
    try:
        first, second = train_twice(data_root, tmp_path, model, precision)
    except PrecisionError as refused:
        pytest.skip(f"bf16 is not used on this CPU: {refused}")
    assert first.precision == second.precision == precision
    assert_same_finite_weights(first, second)
