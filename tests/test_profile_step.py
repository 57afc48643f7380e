"""bench/profile_step.py files each profiled operator in the category its table reports."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import profile_step  # bench/ is not a package: on the path first


@pytest.mark.parametrize(("name", "rank", "category"), [
    ("aten::convolution_backward", 5, "convolution backward, 3D"),
    ("aten::convolution_backward", 4, "convolution backward, 2D"),
    ("aten::mkldnn_convolution", 5, "convolution forward, 3D"),
    ("aten::slow_conv3d_forward", 5, "convolution forward, 3D"),  # PyTorch's own small-volume path
    ("aten::native_batch_norm_backward", 5, "batch norm, 3D"),
    ("aten::threshold_backward", 4, "ReLU, 2D"),
    ("aten::bmm", 3, "matrix products (upsampling)"),
    ("aten::_softmax_backward_data", 4, "softmax and regression"),
    ("autograd::engine::evaluate_function: ConvolutionBackward0", None, "autograd engine"),
    ("aten::empty", None, "other"),
])
def test_operators_are_filed_by_name_and_input_rank(name, rank, category):
    assert profile_step.category_of(name, rank) == category


def test_summary_shares_add_up_and_the_largest_operator_leads():
    profiled = {"step_s": 1.0, "all_step_s": [1.0], "operators": [
        {"name": "aten::mkldnn_convolution", "input_rank": 5, "self_s": 0.6},
        {"name": "aten::mkldnn_convolution", "input_rank": 5, "self_s": 0.2},  # another shape
        {"name": "aten::native_batch_norm", "input_rank": 5, "self_s": 0.15},
        {"name": "aten::empty", "input_rank": None, "self_s": 0.05},
    ]}
    summary = profile_step.summarise(profiled)
    assert summary["profiled_s"] == pytest.approx(1.0)
    assert sum(row["share"] for row in summary["categories"]) == pytest.approx(1.0)
    assert summary["categories"][0] == {"category": "convolution forward, 3D",
                                        "self_s": pytest.approx(0.8), "share": pytest.approx(0.8)}
    assert summary["largest_operators"][0]["self_s"] == pytest.approx(0.8)  # shapes merged
