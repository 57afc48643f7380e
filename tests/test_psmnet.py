"""PSMNet: structure of the original release, cost volume, checkpoints, inference, learning.

Small models (width 8, one hourglass, maxdisp 48, 64x128 inputs, batch 2: small-channel Conv3d
at batch 1 is very slow on CPU) everywhere except where only construction of the full model is
needed.
"""

from __future__ import annotations

import argparse
import io
import re
import subprocess
import sys

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn

from pipeline.engine.training_checkpoint import save_model
from pipeline.engine.training_config import ModelConfig, build_model
from pipeline.models import (
    CheckpointError,
    PSMNet,
    build_concat_cost_volume,
    disparity_regression,
    load_psmnet_checkpoint,
    predict_full_image,
)
from pipeline.models.cost_volume import build_concat_cost_volume_loop
from pipeline.models.feature_extraction import (
    ClampedAvgPool2d,
    FeatureExtraction,
    SubsampledPointwiseConv2d,
)
from pipeline.models.soft_argmax import upsampled_soft_argmax
from pipeline.models.upsampling import (
    linear_interpolation_matrix,
    upsample_height_width,
    upsample_trilinear,
)

SMALL = {"maxdisp": 48, "width": 8, "num_hourglasses": 1}
HEIGHT, WIDTH = 64, 128

# A few state_dict keys of the original release (JiaRenChang/PSMNet, stackhourglass.py).
ORIGINAL_KEYS = [
    "feature_extraction.firstconv.0.0.weight",
    "feature_extraction.firstconv.4.1.running_var",
    "feature_extraction.layer1.2.conv2.1.bias",
    "feature_extraction.layer2.0.downsample.0.weight",
    "feature_extraction.layer2.15.conv1.0.0.weight",
    "feature_extraction.layer3.0.downsample.1.weight",
    "feature_extraction.layer4.2.conv2.0.weight",
    "feature_extraction.branch1.1.0.weight",
    "feature_extraction.branch4.1.1.running_mean",
    "feature_extraction.lastconv.0.0.weight",
    "feature_extraction.lastconv.2.weight",
    "dres0.0.0.weight",
    "dres0.2.1.weight",
    "dres1.2.0.weight",
    "dres2.conv1.0.0.weight",
    "dres2.conv5.0.weight",
    "dres3.conv6.1.bias",
    "dres4.conv4.0.1.running_var",
    "classif1.0.0.weight",
    "classif2.0.1.bias",
    "classif3.2.weight",
]


@pytest.fixture(autouse=True)
def one_cpu_thread():
    """Run on one thread: on a shared 2-core machine, two busy-waiting intra-op threads made the
    overfitting test 40x slower (115 s vs 2.6 s for 10 steps) while other jobs ran."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def random_images(batch=2, height=HEIGHT, width=WIDTH, seed=0):
    generator = torch.Generator().manual_seed(seed)
    left = torch.randn(batch, 3, height, width, generator=generator)
    right = torch.randn(batch, 3, height, width, generator=generator)
    return left, right


def small_model(seed=0, **overrides) -> PSMNet:
    torch.manual_seed(seed)
    return PSMNet(**{**SMALL, **overrides})


# --- structure of the original network -----------------------------------------------------

def test_full_model_has_the_papers_parameter_count():
    model = PSMNet(maxdisp=192)
    assert parameter_count(model) == 5_224_768
    # FACTS: 3.34 M in the 2D feature extractor, the rest (1.89 M) in the 3D part.
    assert parameter_count(model.feature_extraction) == 3_339_552


def test_full_model_keys_are_the_original_releases():
    keys = set(PSMNet(maxdisp=192).state_dict())
    missing = [key for key in ORIGINAL_KEYS if key not in keys]
    assert missing == []
    assert not any(key.startswith("classify") for key in keys)


def test_fewer_hourglasses_keep_original_names_for_what_exists():
    keys = set(small_model(num_hourglasses=2).state_dict())
    assert "dres3.conv1.0.0.weight" in keys and "classif2.2.weight" in keys
    assert not any(key.startswith(("dres4.", "classif3.")) for key in keys)


def test_basic_variant_keys_are_the_original_releases():
    keys = set(PSMNet(maxdisp=192, variant="basic").state_dict())
    for key in ["dres2.0.0.weight", "dres4.2.1.running_mean", "classify.0.0.weight",
                "classify.2.weight", "feature_extraction.lastconv.2.weight"]:
        assert key in keys
    assert not any(key.startswith("classif1") for key in keys)


@pytest.mark.parametrize("arguments", [{"maxdisp": 50}, {"num_hourglasses": 0},
                                       {"num_hourglasses": 4}, {"variant": "gwcnet"}])
def test_bad_constructor_arguments_are_rejected(arguments):
    with pytest.raises(ValueError):
        PSMNet(**{**SMALL, **arguments})


# --- cost volume -------------------------------------------------------------------------

@pytest.mark.parametrize("channels_last", [False, True])
@pytest.mark.parametrize("num_levels", [1, 6, 20])  # 20 > feature width: all-zero levels
def test_vectorised_cost_volume_equals_the_loop_in_values_and_gradients(num_levels,
                                                                        channels_last):
    generator = torch.Generator().manual_seed(1)
    left = torch.randn(2, 3, 5, 17, generator=generator, requires_grad=True)
    right = torch.randn(2, 3, 5, 17, generator=generator, requires_grad=True)
    weights = torch.randn(2, 6, num_levels, 5, 17, generator=generator)

    fast = build_concat_cost_volume(left, right, num_levels, channels_last=channels_last)
    fast_grads = torch.autograd.grad((fast * weights).sum(), (left, right))
    loop = build_concat_cost_volume_loop(left, right, num_levels)
    loop_grads = torch.autograd.grad((loop * weights).sum(), (left, right))

    assert fast.shape == (2, 6, num_levels, 5, 17)
    layout = torch.channels_last_3d if channels_last else torch.contiguous_format
    assert fast.is_contiguous(memory_format=layout)
    torch.testing.assert_close(fast, loop, rtol=0, atol=0)
    for fast_grad, loop_grad in zip(fast_grads, loop_grads, strict=True):
        torch.testing.assert_close(fast_grad, loop_grad)


def test_cost_volume_pairs_left_x_with_right_x_minus_d():
    left = torch.arange(8.0).view(1, 1, 1, 8)
    right = 100 + torch.arange(8.0).view(1, 1, 1, 8)
    volume = build_concat_cost_volume(left, right, 4)
    d, x = 3, 5
    assert volume[0, 0, d, 0, x] == left[0, 0, 0, x]
    assert volume[0, 1, d, 0, x] == right[0, 0, 0, x - d]
    assert volume[0, :, d, 0, :d].abs().sum() == 0  # no partner: zero in both halves


# --- regression and forward ----------------------------------------------------------------

def test_disparity_regression_is_the_expectation_over_levels():
    levels = 12
    one_hot = F.one_hot(torch.tensor([[[7]]]), levels).permute(0, 3, 1, 2).float()
    uniform = torch.full((1, levels, 1, 1), 1.0 / levels)
    assert disparity_regression(one_hot).item() == 7.0
    assert disparity_regression(uniform).item() == pytest.approx((levels - 1) / 2)


@pytest.mark.parametrize("variant, num_hourglasses, expected_outputs",
                         [("stackhourglass", 1, 1), ("stackhourglass", 3, 3), ("basic", 3, 1)])
def test_train_mode_returns_one_map_per_head_and_eval_mode_the_final_one(
        variant, num_hourglasses, expected_outputs):
    model = small_model(variant=variant, num_hourglasses=num_hourglasses)
    left, right = random_images()

    model.train()
    outputs = model(left, right)
    assert isinstance(outputs, tuple) and len(outputs) == expected_outputs
    for disparity in outputs:
        assert disparity.shape == (2, HEIGHT, WIDTH)

    model.eval()
    with torch.no_grad():
        disparity = model(left, right)
    assert disparity.shape == (2, HEIGHT, WIDTH)
    # Soft-argmax over levels 0..maxdisp-1 stays inside that range.
    assert disparity.min() >= 0 and disparity.max() <= SMALL["maxdisp"] - 1


def test_input_not_a_multiple_of_16_is_rejected_with_the_fix():
    model = small_model().eval()
    left, right = random_images(height=60)
    with pytest.raises(ValueError, match="predict_full_image"):
        model(left, right)


def test_spp_works_on_small_crops():
    features = FeatureExtraction(width=8)
    image = torch.randn(2, 3, HEIGHT, WIDTH)
    assert features(image).shape == (2, 8, HEIGHT // 4, WIDTH // 4)


@pytest.mark.parametrize("size", [(64, 64), (33, 47)])  # odd sizes: the last row and column
def test_subsampled_pointwise_conv_is_the_strided_1x1_conv(size):
    generator = torch.Generator().manual_seed(0)
    strided = nn.Conv2d(8, 16, kernel_size=1, stride=2, bias=False).double()
    subsampled = SubsampledPointwiseConv2d(8, 16, stride=2).double()
    subsampled.load_state_dict(strided.state_dict(), strict=True)
    x = torch.randn(2, 8, *size, generator=generator, dtype=torch.float64, requires_grad=True)
    weights = torch.randn(2, 16, (size[0] + 1) // 2, (size[1] + 1) // 2, generator=generator,
                          dtype=torch.float64)

    expected = strided(x)
    expected_grads = torch.autograd.grad((expected * weights).sum(), (x, strided.weight))
    actual = subsampled(x)
    actual_grads = torch.autograd.grad((actual * weights).sum(), (x, subsampled.weight))
    torch.testing.assert_close(actual, expected)
    for actual_grad, expected_grad in zip(actual_grads, expected_grads, strict=True):
        torch.testing.assert_close(actual_grad, expected_grad)


def test_width_8_features_train_channels_last_without_onednn_crashing():
    """oneDNN's weight gradient of a strided 1x1 conv on a channels-last input of 8 channels
    corrupts memory (torch 2.14.1, CPU): the shortcut of layer2 must not run it. A fresh
    process, so that a crash fails this test instead of ending the run."""
    script = (
        "import torch\n"
        "from pipeline.models.feature_extraction import FeatureExtraction\n"
        "torch.manual_seed(0)\n"
        "features = FeatureExtraction(width=8)\n"
        "for _ in range(3):\n"
        "    features(torch.randn(2, 3, 128, 256)).square().mean().backward()\n"
        "assert features.layer2[0].downsample[0].weight.grad.abs().sum() > 0\n"
        "print('trained')\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=300, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "trained"


def test_clamped_pooling_is_the_original_pooling_where_that_works():
    x = torch.randn(1, 2, 70, 140)  # features of a 280x560 input
    torch.testing.assert_close(ClampedAvgPool2d(64)(x), nn.AvgPool2d(64, stride=64)(x))
    small = torch.randn(1, 2, 16, 32)
    torch.testing.assert_close(ClampedAvgPool2d(64)(small),
                               small.mean(dim=(2, 3), keepdim=True))


def test_align_corners_option_reaches_the_upsampling():
    model_false = small_model(align_corners=False).eval()
    model_true = small_model(align_corners=True).eval()
    model_true.load_state_dict(model_false.state_dict())
    left, right = random_images()
    with torch.no_grad():
        assert not torch.allclose(model_false(left, right), model_true(left, right))


def test_gradients_are_finite_and_reach_every_parameter():
    model = small_model().train()
    left, right = random_images()
    target = torch.full((2, HEIGHT, WIDTH), 10.0)
    outputs = model(left, right)
    sum(F.smooth_l1_loss(disparity, target) for disparity in outputs).backward()
    for name, parameter in model.named_parameters():
        assert parameter.grad is not None, name
        assert torch.isfinite(parameter.grad).all(), name
    assert sum(parameter.grad.abs().sum() for parameter in model.parameters()) > 0


def test_forward_and_backward_under_cpu_autocast():
    model = small_model().train()
    left, right = random_images()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        outputs = model(left, right)
    assert outputs[-1].dtype == torch.float32  # regression runs in float32
    assert torch.isfinite(outputs[-1]).all()
    outputs[-1].mean().backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


@pytest.mark.parametrize("align_corners", [False, True])
@pytest.mark.parametrize("size_in, size_out", [((3, 4, 8), (12, 16, 32)), ((5, 2, 7), (9, 4, 7))])
def test_separable_upsampling_equals_trilinear_in_values_and_gradients(align_corners, size_in,
                                                                        size_out):
    volume = torch.randn(2, 1, *size_in, dtype=torch.float64, requires_grad=True)
    reference = F.interpolate(volume, size=size_out, mode="trilinear",
                              align_corners=align_corners)
    ours = upsample_trilinear(volume, size_out, align_corners)
    assert ours.dtype == torch.float32  # the soft-argmax after it wants float32
    torch.testing.assert_close(ours.double(), reference, rtol=0, atol=1e-5)
    weights = torch.randn_like(reference)
    grad_reference, = torch.autograd.grad((reference * weights).sum(), volume)
    grad_ours, = torch.autograd.grad((ours.double() * weights).sum(), volume)
    torch.testing.assert_close(grad_ours, grad_reference, rtol=0, atol=1e-4)


def test_interpolation_matrix_rows_are_linear_weights_summing_to_one():
    matrix = linear_interpolation_matrix(4, 8, align_corners=True)
    assert matrix.shape == (8, 4)
    torch.testing.assert_close(matrix.sum(dim=1), torch.ones(8))
    assert (matrix > 0).sum(dim=1).max() <= 2  # each output mixes at most two inputs
    torch.testing.assert_close(matrix[0], torch.tensor([1.0, 0, 0, 0]))
    torch.testing.assert_close(matrix[-1], torch.tensor([0, 0, 0, 1.0]))


def test_upsampling_stays_float32_under_autocast():
    volume = torch.randn(1, 1, 3, 4, 8)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = upsample_trilinear(volume.bfloat16(), (12, 16, 32), False)
    assert out.dtype == torch.float32
    reference = F.interpolate(volume.bfloat16().float(), size=(12, 16, 32), mode="trilinear")
    torch.testing.assert_close(out, reference, rtol=0, atol=1e-5)


def whole_volume_soft_argmax(cost: torch.Tensor, align_corners: bool, size) -> torch.Tensor:
    """What the banded soft-argmax replaces: the whole volume upsampled, softmax, expectation."""
    volume = F.interpolate(cost, size=size, mode="trilinear", align_corners=align_corners)
    return disparity_regression(F.softmax(volume.squeeze(1), dim=1))


@pytest.mark.parametrize("align_corners", [False, True])
@pytest.mark.parametrize("band_elements", [1 << 20, 700])  # one band; bands of 2 rows + a rest
def test_banded_soft_argmax_equals_the_whole_volume_one_in_values_and_gradients(
        align_corners, band_elements):
    cost = (3 * torch.randn(2, 1, 6, 5, 8, dtype=torch.float64)).requires_grad_()
    size = (24, 20, 32)
    reference = whole_volume_soft_argmax(cost, align_corners, size)
    along_depth = linear_interpolation_matrix(6, 24, align_corners)
    ours = upsampled_soft_argmax(upsample_height_width(cost, size[1:], align_corners).squeeze(1),
                                 along_depth, band_elements)
    assert ours.shape == (2, 20, 32) and ours.dtype == torch.float32
    torch.testing.assert_close(ours.double(), reference, rtol=0, atol=1e-4)
    weights = torch.randn_like(reference)
    grad_reference, = torch.autograd.grad((reference * weights).sum(), cost)
    grad_ours, = torch.autograd.grad((ours.double() * weights).sum(), cost)
    torch.testing.assert_close(grad_ours, grad_reference, rtol=0, atol=1e-4)


def test_banded_soft_argmax_gradient_passes_gradcheck():
    """The hand-written backward against finite differences, in float64, over several bands."""
    from pipeline.models.soft_argmax import _BandedSoftArgmax

    cost = torch.randn(5, 4, 3, dtype=torch.float64, requires_grad=True)
    along_depth = linear_interpolation_matrix(3, 12, False).double()
    assert torch.autograd.gradcheck(
        lambda c: _BandedSoftArgmax.apply(c, along_depth, 2 * 4 * 12), (cost,))


def test_the_training_path_gives_the_inference_path_disparity():
    """Train mode with autograd takes the banded soft-argmax, inference the whole volume: the
    same map to float rounding, also under bf16 autocast (both stay float32)."""
    model = small_model(negate_cost=True)
    cost = torch.randn(1, 1, SMALL["maxdisp"] // 4, 8, 16)
    with torch.no_grad():
        inference = model._cost_to_disparity(cost, 32, 64)
    training = model._cost_to_disparity(cost.clone().requires_grad_(), 32, 64)
    assert "BandedSoftArgmax" in type(training.grad_fn.next_functions[0][0]).__name__
    torch.testing.assert_close(training.detach(), inference, rtol=0, atol=1e-4)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        under_autocast = model._cost_to_disparity(cost.bfloat16().requires_grad_(), 32, 64)
    assert under_autocast.dtype == torch.float32
    torch.testing.assert_close(under_autocast.detach(), model._cost_to_disparity(
        cost.bfloat16().float(), 32, 64).detach(), rtol=0, atol=1e-4)


def test_channels_last_volumes_give_the_values_of_contiguous_ones():
    """The CPU forward makes the cost volume channels-last for speed: no value may change."""
    model = small_model().eval()
    volume = torch.randn(2, 2 * SMALL["width"], 12, 16, 32)
    with torch.no_grad():
        contiguous = model.classif1(model.dres0(volume))
        channels_last = model.classif1(model.dres0(
            volume.contiguous(memory_format=torch.channels_last_3d)))
    torch.testing.assert_close(channels_last, contiguous, rtol=1e-4, atol=1e-4)


def test_every_3d_convolution_gets_a_channels_last_input_on_the_cpu():
    """The cost volume is channels-last on the CPU from the first 3D convolution on, and the 2D
    features are where this CPU's rule says so (AVX-512: volume_layout.channels_last_2d_pays).
    At batch 1 PyTorch runs small volumes through its own kernel, which returns the default
    layout (the 1/16 volume here); the aggregation's convolutions put their output back into
    channels-last (pipeline.models.volume_layout), so that no later one runs on the slower
    layout."""
    from pipeline.models.volume_layout import channels_last_2d_pays

    model = small_model(num_hourglasses=3, maxdisp=64).eval()
    channels_last = {}

    def record(name):
        def hook(module, args, output):
            layout = torch.channels_last if args[0].dim() == 4 else torch.channels_last_3d
            # a 1x1 map (the coarsest pooling branch) is in both layouts at once
            if not (args[0].is_contiguous() and args[0].is_contiguous(memory_format=layout)):
                channels_last[name] = args[0].is_contiguous(memory_format=layout)
        return hook

    convolutions = {name: module for name, module in model.named_modules()
                    if isinstance(module, (nn.Conv2d, nn.Conv3d, nn.ConvTranspose3d))}
    assert any(isinstance(module, nn.Conv2d) for module in convolutions.values())
    for name, module in convolutions.items():
        module.register_forward_hook(record(name))
    image = torch.randn(1, 3, 128, 416)
    with torch.no_grad():
        model(image, image)
        features = model.feature_extraction(image)
    is_2d = {name: isinstance(module, nn.Conv2d) for name, module in convolutions.items()}
    assert sum(not is_2d[name] for name in channels_last) == sum(not v for v in is_2d.values())
    assert sum(is_2d[name] for name in channels_last) > 10
    assert [name for name, is_last in channels_last.items()
            if not is_2d[name] and not is_last] == []
    expected_2d = channels_last_2d_pays(image.device)
    assert [name for name, is_last in channels_last.items()
            if is_2d[name] and is_last != expected_2d] == []
    assert features.is_contiguous(memory_format=torch.channels_last)  # the volume's source


def test_2d_features_run_channels_last_only_on_avx512_cpus():
    """On AVX2-only CPUs oneDNN's channels-last 2D weight gradient is the slower kernel
    (docs/WHAT-WE-TRIED.md); CUDA keeps the default layout."""
    from pipeline.models.volume_layout import channels_last_2d_pays

    cpu = torch.device("cpu")
    assert channels_last_2d_pays(cpu, "AVX512")
    assert not channels_last_2d_pays(cpu, "AVX2")
    assert not channels_last_2d_pays(cpu, "DEFAULT")
    assert not channels_last_2d_pays(torch.device("cuda"), "AVX512")


@pytest.mark.parametrize("transposed", [False, True])
def test_small_batch_1_volumes_are_convolved_by_onednn_with_the_same_values(transposed):
    """PyTorch gives a float32 volume at batch 1 with batch x channels x depth x height <= 20480
    its own, slower kernel (the paper network's 1/16 volume, this shape); our convolutions run it
    with depth and width swapped, which oneDNN takes: same values and gradients, and none of
    PyTorch's slow_conv kernels in the forward or the backward."""
    from pipeline.models.volume_layout import ChannelsLastConv3d, ChannelsLastConvTranspose3d

    torch.manual_seed(0)
    options = {"kernel_size": (3, 1, 5), "padding": (1, 0, 2), "stride": (1, 2, 1)}
    if transposed:
        ours = ChannelsLastConvTranspose3d(64, 64, **options, output_padding=(0, 1, 0))
        plain = nn.ConvTranspose3d(64, 64, **options, output_padding=(0, 1, 0))
    else:
        ours, plain = ChannelsLastConv3d(64, 64, **options), nn.Conv3d(64, 64, **options)
    plain.load_state_dict(ours.state_dict())
    volume = torch.randn(1, 64, 12, 16, 32)
    outputs, gradients = [], []
    for module in (ours, plain):
        x = volume.clone().requires_grad_()
        with torch.profiler.profile() as profile:
            out = module(x)
            out.square().sum().backward()
        kernels = {event.name for event in profile.events() if "slow_conv" in event.name}
        outputs.append(out)
        gradients.append((x.grad, module.weight.grad, module.bias.grad))
        assert bool(kernels) == (module is plain), kernels  # the plain one shows the rule holds
    torch.testing.assert_close(outputs[0], outputs[1], rtol=1e-5, atol=1e-5)
    for ours_grad, plain_grad in zip(*gradients):  # sums over the volume: rounding to scale
        torch.testing.assert_close(ours_grad, plain_grad, rtol=1e-4,
                                   atol=1e-5 * plain_grad.abs().max().item())
    assert outputs[0].is_contiguous(memory_format=torch.channels_last_3d)


# --- checkpoints ---------------------------------------------------------------------------

def assert_same_state(model_a: nn.Module, model_b: nn.Module):
    state_b = model_b.state_dict()
    for key, value in model_a.state_dict().items():
        torch.testing.assert_close(value, state_b[key], rtol=0, atol=0, msg=key)


def test_original_checkpoint_format_round_trips_strictly(tmp_path):
    saved = small_model(seed=1)
    with torch.no_grad():  # non-default BN statistics, so that buffers are checked too
        saved.dres0[0][1].running_mean.uniform_()
    path = tmp_path / "checkpoint_10.tar"
    # As the original's finetune.py: a DataParallel model's state_dict plus metadata.
    state = {"module." + key: value for key, value in saved.state_dict().items()}
    torch.save({"epoch": 10, "state_dict": state, "train_loss": 0.42}, path)

    loaded = small_model(seed=2)
    result = load_psmnet_checkpoint(path, loaded, strict=True)
    assert result.missing_keys == [] and result.unexpected_keys == []
    assert_same_state(saved, loaded)


def test_bare_state_dict_without_num_batches_tracked_loads(tmp_path):
    # Checkpoints from PyTorch < 0.4.1 have no BatchNorm num_batches_tracked buffers.
    saved = small_model(seed=1)
    state = {key: value for key, value in saved.state_dict().items()
             if not key.endswith("num_batches_tracked")}
    path = tmp_path / "bare.pth"
    torch.save(state, path)
    loaded = small_model(seed=2)
    load_psmnet_checkpoint(path, loaded)
    assert_same_state(saved, loaded)


def test_missing_checkpoint_names_the_file(tmp_path):
    path = tmp_path / "absent.tar"
    with pytest.raises(CheckpointError, match=r"absent\.tar"):
        load_psmnet_checkpoint(path, small_model())


def test_mismatching_keys_name_the_file_and_the_keys(tmp_path):
    path = tmp_path / "two_hourglasses.pth"
    torch.save({"state_dict": small_model(num_hourglasses=2).state_dict()}, path)
    model = small_model(num_hourglasses=1)
    expected = r"two_hourglasses\.pth.*missing none, unexpected \d+ \(classif2"
    with pytest.raises(CheckpointError, match=expected):
        load_psmnet_checkpoint(path, model)
    result = load_psmnet_checkpoint(path, model, strict=False)
    assert any(key.startswith("classif2.") for key in result.unexpected_keys)


def test_mismatching_shapes_are_summed_up_in_one_line(tmp_path):
    # A bare state_dict stores no settings: the shapes that differ, counted, a few shown.
    path = tmp_path / "width16.pth"
    torch.save(small_model(width=16).state_dict(), path)
    for strict in (True, False):  # shapes must fit even when keys need not
        with pytest.raises(CheckpointError) as raised:
            load_psmnet_checkpoint(path, small_model(width=8), strict=strict)
        message = str(raised.value)
        assert message.startswith(f"{path}: ")
        assert re.search(r"\d+ tensors differ in shape", message)
        assert "(feature_extraction.firstconv.0.0.weight: checkpoint 16x3x3x3, model 8x3x3x3;" in message
        assert "\n" not in message and len(message) < 700


def test_model_pt_of_other_settings_names_the_settings(tmp_path):
    path = tmp_path / "model.pt"
    trained = ModelConfig(maxdisp=48, width=16, num_hourglasses=2)
    save_model(path, build_model(trained).state_dict(), trained)
    with pytest.raises(CheckpointError) as raised:
        load_psmnet_checkpoint(path, small_model(width=8, num_hourglasses=1))
    assert str(raised.value) == (
        f"{path}: checkpoint was trained with width 16, num_hourglasses 2; this model has "
        "width 8, num_hourglasses 1. Build the model with the checkpoint's settings, or give a "
        "checkpoint of this model's settings"
    )


def _saved_bytes() -> bytes:
    buffer = io.BytesIO()
    torch.save({"state_dict": small_model().state_dict()}, buffer)
    return buffer.getvalue()


@pytest.mark.parametrize("content", [
    pytest.param(lambda: _saved_bytes()[: len(_saved_bytes()) // 2], id="truncated"),
    pytest.param(lambda: np.random.default_rng(0).bytes(4096), id="random-bytes"),
    pytest.param(lambda: b"not a checkpoint", id="text"),
    pytest.param(lambda: b"", id="empty"),
])
def test_unreadable_checkpoint_is_named_and_no_unsafe_load_is_suggested(tmp_path, content):
    path = tmp_path / "broken.tar"
    path.write_bytes(content())
    with pytest.raises(CheckpointError) as raised:
        load_psmnet_checkpoint(path, small_model())
    message = str(raised.value)
    assert message.startswith(f"{path}: not a checkpoint of this project")
    assert "weights_only" not in message and "\n" not in message
    assert raised.value.__cause__ is None and raised.value.__suppress_context__


def test_a_checkpoint_cut_at_any_length_says_truncated_and_a_folder_says_folder(tmp_path):
    whole = _saved_bytes()
    path = tmp_path / "cut.pt"
    for length in sorted({1, 64, 1000, 20_000, *range(0, len(whole), len(whole) // 23)} - {0}):
        path.write_bytes(whole[:length])
        with pytest.raises(CheckpointError) as raised:
            load_psmnet_checkpoint(path, small_model())
        message = str(raised.value)
        assert message.startswith(f"{path}: not a checkpoint of this project"), (length, message)
        assert "cannot be read" not in message and "\n" not in message
    with pytest.raises(CheckpointError, match="is a folder, not a checkpoint file"):
        load_psmnet_checkpoint(tmp_path, small_model())


def test_checkpoint_holding_python_objects_is_refused_safely(tmp_path):
    # e.g. a training script that saved its argparse namespace next to the weights
    path = tmp_path / "with_args.tar"
    torch.save({"state_dict": small_model().state_dict(), "args": argparse.Namespace(lr=1)}, path)
    with pytest.raises(CheckpointError) as raised:
        load_psmnet_checkpoint(path, small_model())
    message = str(raised.value)
    assert "not a checkpoint of this project" in message and "argparse.Namespace" in message
    assert "weights_only" not in message


# --- full-image inference ------------------------------------------------------------------

def test_predict_full_image_returns_the_input_size_for_odd_sizes():
    model = small_model().train()
    left, right = random_images(height=37, width=101)
    disparity = predict_full_image(model, left, right)

    assert disparity.shape == (2, 37, 101)
    assert not disparity.requires_grad
    assert model.training  # the caller's mode is restored

    # Same as padding by hand (11 rows on top, 11 columns on the right) and cropping.
    model.eval()
    with torch.no_grad():
        padded = model(F.pad(left, (0, 11, 11, 0)), F.pad(right, (0, 11, 11, 0)))
    torch.testing.assert_close(disparity, padded[:, 11:, :101])


# --- learning ------------------------------------------------------------------------------

def normalise(image: torch.Tensor) -> torch.Tensor:
    """[0, 1] texture -> roughly zero-mean, unit-variance, like ImageNet-normalised images."""
    return (image - 0.5) / 0.25


def make_plane_stereo_pair(seed: int, height=HEIGHT, width=WIDTH):
    """Random-texture pair with a known disparity field of three fronto-parallel planes.

    The left image samples the right one at x - d(x); columns with x - d < 0 are invalid.
    """
    generator = torch.Generator().manual_seed(seed)
    # Texture at half resolution, upsampled: features at 1/4 resolution still see it.
    right = F.interpolate(torch.rand(1, 3, height // 2, width // 2, generator=generator),
                          size=(height, width), mode="bilinear", align_corners=False)[0]
    disparity = torch.full((height, width), 6.0)
    disparity[10:40, 20:60] = 14.0
    disparity[30:60, 70:110] = 24.0
    source_column = torch.arange(width).view(1, width) - disparity.long()
    valid = source_column >= 0
    index = source_column.clamp(min=0).unsqueeze(0).expand(3, height, width)
    left = torch.gather(right, 2, index)
    return normalise(left), normalise(right), disparity, valid


def test_small_psmnet_overfits_one_generated_stereo_pair():
    pairs = [make_plane_stereo_pair(seed) for seed in (1, 2)]
    left, right, disparity, valid = (torch.stack(items) for items in zip(*pairs, strict=True))
    model = small_model().train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3, betas=(0.9, 0.999))

    losses = []
    for _ in range(30):
        outputs = model(left, right)
        loss = sum(F.smooth_l1_loss(output[valid], disparity[valid]) for output in outputs)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())

    assert losses[-1] < losses[0] / 5, losses


def test_prediction_under_bf16_autocast_is_float32_and_near_fp32():
    model = small_model().eval()
    left, right = random_images()
    fp32 = predict_full_image(model, left, right)
    bf16 = predict_full_image(model, left, right, precision="bf16")
    assert bf16.dtype == torch.float32 and bf16.shape == fp32.shape
    assert not torch.equal(bf16, fp32)  # the precision acted
    assert (bf16 - fp32).abs().mean() < 2.0  # px; random weights amplify rounding


def test_precision_settings_are_checked_against_the_device():
    from pipeline.runtime import PrecisionError, autocast, needs_grad_scaler

    with pytest.raises(PrecisionError, match="unknown"):
        autocast("int8", torch.device("cpu"))
    with pytest.raises(PrecisionError, match="CUDA only"):
        autocast("fp16", torch.device("cpu"))
    with autocast("bf16", torch.device("cpu")):
        assert torch.matmul(torch.ones(2, 2), torch.ones(2, 2)).dtype == torch.bfloat16
    with autocast("fp32", torch.device("cpu")):
        assert torch.matmul(torch.ones(2, 2), torch.ones(2, 2)).dtype == torch.float32
    assert needs_grad_scaler("fp16") and not needs_grad_scaler("bf16")


def test_auto_precision_is_fp16_on_cuda_and_bf16_only_on_cpus_with_bf16_hardware():
    from pipeline.machine import cpu_flags
    from pipeline.runtime import NATIVE_BF16_FLAGS, resolve_precision

    cpu = torch.device("cpu")
    native = bool(cpu_flags(NATIVE_BF16_FLAGS))
    assert resolve_precision("auto", cpu) == ("bf16" if native else "fp32")
    assert resolve_precision("auto", torch.device("cuda", 0)) == "fp16"
    for explicit in ("fp32", "bf16"):
        assert resolve_precision(explicit, cpu) == explicit


@pytest.mark.parametrize("variant", ["stackhourglass", "basic"])
def test_activation_checkpointing_gives_the_plain_gradients_and_batchnorm_statistics(variant):
    plain = small_model(variant=variant, num_hourglasses=2).train()
    recomputed = small_model(variant=variant, num_hourglasses=2).train()
    recomputed.load_state_dict(plain.state_dict())
    recomputed.activation_checkpointing = True
    left, right = random_images()
    target = torch.full((2, HEIGHT, WIDTH), 10.0)
    for model in (plain, recomputed):
        sum(F.smooth_l1_loss(d, target) for d in model(left, right)).backward()
    plain_state, recomputed_state = plain.state_dict(), recomputed.state_dict()
    for key, value in plain_state.items():  # running statistics, batch counters: as plain
        torch.testing.assert_close(recomputed_state[key], value, rtol=0, atol=0, msg=key)
    for (name, a), b in zip(plain.named_parameters(), recomputed.parameters()):
        torch.testing.assert_close(b.grad, a.grad, rtol=1e-5, atol=1e-6, msg=name)
