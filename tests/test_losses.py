"""The paper's losses on tiny tensors, against values computed by hand.

smooth_L1(x) = 0.5 x^2 for |x| < 1, |x| - 0.5 otherwise. f * B = 100 px * m, so Z = 100 / d.
"""

import math

import pytest
import torch

from pipeline.losses import LossConfig, stereo_loss

# One 2 x 3 image. Row 0 is all used; row 1: no ground truth (valid False), ground truth
# beyond maxdisp (200 > 192), and true depth 100 m beyond depth_max (disparity loss only).
TRUE = [[10.0, 20.0, 50.0], [0.0, 200.0, 1.0]]
VALID = [[True, True, True], [False, True, True]]
PRED = [[12.5, 20.0, 40.0], [7.0, 100.0, 1.5]]
FOREGROUND = [[True, False, False], [True, True, False]]  # fg only counts at (0, 0)

# disparity errors 2.5, 0, 10, 0.5 -> smooth-L1 2.0, 0, 9.5, 0.125 over 4 pixels
L_DISP = (2.0 + 0.0 + 9.5 + 0.125) / 4
# depths: true 10, 5, 2 m; predicted 8, 5, 2.5 m -> smooth-L1 1.5, 0, 0.125 over 3 pixels
L_DEPTH = (1.5 + 0.0 + 0.125) / 3
L_FG = 1.5  # pixel (0, 0)
L_BG = (0.0 + 0.125) / 2


def make_batch(true=(TRUE,), valid=(VALID,), foreground=(FOREGROUND,), focal_baseline=(100.0,)):
    """A loss batch from (B, H, W) nested lists."""
    return {
        "disparity": torch.tensor(true),
        "valid": torch.tensor(valid),
        "foreground": torch.tensor(foreground),
        "focal_baseline": torch.tensor(focal_baseline),
    }


def prediction(values=PRED):
    return torch.tensor([values]).requires_grad_(True)


@pytest.mark.parametrize(
    "variant, lam, beta, expected",
    [
        ("disp", 0.6, 1.0, L_DISP),
        ("depth", 0.6, 1.0, L_DEPTH),
        ("disp+depth", 0.6, 2.0, L_DISP + 2.0 * L_DEPTH),
        ("disp+fgbg", 0.6, 1.0, L_DISP + 0.6 * L_FG + 0.4 * L_BG),
        ("disp+fgbg", 0.3, 0.5, L_DISP + 0.5 * (0.3 * L_FG + 0.7 * L_BG)),
        ("disp+fgbg", 1.0, 1.0, L_DISP + L_FG),  # lambda = 1: the fg term only
        ("disp+fgbg", 0.0, 1.0, L_DISP + L_BG),  # lambda = 0: the bg term only
    ],
)
def test_each_variant_matches_hand_values(variant, lam, beta, expected):
    config = LossConfig(variant=variant, lam=lam, beta=beta)
    total, parts = stereo_loss(prediction(), make_batch(), config)
    assert total.item() == pytest.approx(expected, rel=1e-6)
    assert parts["total"] == pytest.approx(expected, rel=1e-6)
    # the logged parts are the same whatever the variant
    assert parts["disp"] == pytest.approx(L_DISP, rel=1e-6)
    assert parts["depth"] == pytest.approx(L_DEPTH, rel=1e-6)
    assert parts["depth_fg"] == pytest.approx(L_FG, rel=1e-6)
    assert parts["depth_bg"] == pytest.approx(L_BG, rel=1e-6)
    assert all(isinstance(value, float) for value in parts.values())


def test_depth_gradient_matches_hand_value_and_ignored_pixels_get_none():
    pred = prediction()
    total, _ = stereo_loss(pred, make_batch(), LossConfig(variant="depth"))
    total.backward()
    # pixel (0, 0): Z_pred = 100 / d = 8 < Z_gt = 10, |error| >= 1 so dL/dZ = -1 / 3;
    # dZ/dd = -100 / 12.5^2 = -0.64 -> dL/dd = 0.64 / 3
    assert pred.grad[0, 0, 0].item() == pytest.approx(0.64 / 3, rel=1e-6)
    assert pred.grad[0, 0, 1].item() == 0.0  # exact prediction
    # no ground truth, beyond maxdisp, beyond depth_max: out of the depth loss
    assert pred.grad[0, 1].tolist() == [0.0, 0.0, 0.0]


def test_disparity_gradient_ignores_pixels_outside_zero_maxdisp():
    pred = prediction()
    total, _ = stereo_loss(pred, make_batch(), LossConfig(variant="disp"))
    total.backward()
    # smooth-L1 slope is sign(e) for |e| >= 1, e for |e| < 1; mean over 4 pixels
    assert pred.grad.flatten().tolist() == pytest.approx([0.25, 0.0, -0.25, 0.0, 0.0, 0.125])


def test_maxdisp_and_depth_range_are_configurable():
    # maxdisp 30 also drops d_gt = 50 from both terms
    total, parts = stereo_loss(prediction(), make_batch(), LossConfig(variant="disp", maxdisp=30))
    assert total.item() == pytest.approx((2.0 + 0.0 + 0.125) / 3)
    assert parts["depth"] == pytest.approx((1.5 + 0.0) / 2)
    # depth range [3, 200] m: Z = 2 m leaves, Z = 100 m (d = 1.5 predicted -> 66.7 m) joins
    config = LossConfig(variant="depth", depth_min=3.0, depth_max=200.0)
    total, _ = stereo_loss(prediction(), make_batch(), config)
    assert total.item() == pytest.approx((1.5 + 0.0 + (100.0 - 100.0 / 1.5 - 0.5)) / 3, rel=1e-6)


def test_pooled_over_the_batch_not_per_image_and_uses_each_focal_baseline():
    # image 0: one pixel, d 10 -> 12.5 (Z 10 -> 8 with f*B 100); image 1: two pixels with
    # f*B = 200: d 20 -> 20 (Z 10 -> 10) and d 40 -> 50 (Z 5 -> 4)
    batch = make_batch(
        true=[[[10.0, 0.0]], [[20.0, 40.0]]],
        valid=[[[True, False]], [[True, True]]],
        foreground=[[[False, False]], [[False, False]]],
        focal_baseline=(100.0, 200.0),
    )
    pred = torch.tensor([[[12.5, 0.0]], [[20.0, 50.0]]], requires_grad=True)
    total, parts = stereo_loss(pred, batch, LossConfig(variant="disp+depth"))
    disp = (2.0 + 0.0 + 9.5) / 3  # pooled: 3.833; the mean of per-image means would be 3.375
    depth = (1.5 + 0.0 + 0.5) / 3  # the bg term equals it here: every pixel is background
    assert parts["disp"] == pytest.approx(disp, rel=1e-6)
    assert parts["depth"] == pytest.approx(depth, rel=1e-6)
    assert parts["depth_bg"] == pytest.approx(depth, rel=1e-6)
    assert total.item() == pytest.approx(disp + depth, rel=1e-6)


def test_output_weights_align_to_the_last_outputs():
    config = LossConfig(variant="disp+fgbg")
    base = torch.tensor([PRED])
    shifts = (0.3, -0.2, 0.0)
    single = [stereo_loss(base + shift, make_batch(), config)[0].item() for shift in shifts]
    three = tuple((base + shift).requires_grad_(True) for shift in shifts)
    total, parts = stereo_loss(three, make_batch(), config)
    expected = 0.5 * single[0] + 0.7 * single[1] + 1.0 * single[2]
    assert total.item() == pytest.approx(expected, rel=1e-6)
    assert parts["total"] == pytest.approx(total.item(), rel=1e-6)
    two, _ = stereo_loss(three[1:], make_batch(), config)
    assert two.item() == pytest.approx(0.7 * single[1] + 1.0 * single[2], rel=1e-6)
    one, _ = stereo_loss(three[2], make_batch(), config)  # a bare tensor: weight 1.0
    assert one.item() == pytest.approx(single[2], rel=1e-6)
    # the weighted parts add up the same way: disp part of the final map is L_DISP
    assert parts["disp"] == pytest.approx(
        0.5 * stereo_loss(three[0], make_batch(), config)[1]["disp"]
        + 0.7 * stereo_loss(three[1], make_batch(), config)[1]["disp"] + L_DISP, rel=1e-6
    )
    with pytest.raises(ValueError, match="output_weights"):
        stereo_loss(three + (base,), make_batch(), config)


def test_batch_without_foreground_gives_finite_loss_and_gradients():
    no_foreground = [[[False] * 3, [False] * 3]]
    pred = prediction()
    config = LossConfig(variant="disp+fgbg", lam=0.6)
    total, parts = stereo_loss(pred, make_batch(foreground=no_foreground), config)
    total.backward()
    assert parts["depth_fg"] == 0.0
    assert parts["depth_bg"] == pytest.approx(L_DEPTH, rel=1e-6)
    assert total.item() == pytest.approx(L_DISP + 0.4 * L_DEPTH, rel=1e-6)
    assert torch.isfinite(pred.grad).all()


def test_batch_without_any_ground_truth_gives_zero_loss_and_zero_gradients():
    pred = prediction()
    nothing_valid = [[[False] * 3, [False] * 3]]
    total, parts = stereo_loss(pred, make_batch(valid=nothing_valid), LossConfig())
    total.backward()
    assert total.item() == 0.0 and parts == {key: 0.0 for key in parts}
    assert pred.grad.abs().sum().item() == 0.0


@pytest.mark.parametrize("near_zero", [0.0, 1e-8, 1e-4, -0.5])
def test_gradient_finite_as_predicted_disparity_goes_to_zero(near_zero):
    pred = torch.tensor([PRED])
    pred[0, 0, 0] = near_zero
    pred.requires_grad_(True)
    for variant in ("depth", "disp+depth", "disp+fgbg"):
        pred.grad = None
        total, _ = stereo_loss(pred, make_batch(), LossConfig(variant=variant))
        total.backward()
        assert math.isfinite(total.item())
        assert torch.isfinite(pred.grad).all()


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_half_precision_outputs_do_not_overflow(dtype):
    # an autocast model may return float16: f * B / MIN_DISPARITY = 1e5 m overflows float16
    pred = torch.tensor([PRED])
    pred[0, 0, 1] = 0.0
    pred = pred.to(dtype).requires_grad_(True)
    total, _ = stereo_loss(pred, make_batch(), LossConfig(variant="depth"))
    total.backward()
    assert total.dtype == torch.float32 and math.isfinite(total.item())
    assert torch.isfinite(pred.grad.float()).all()


def test_shape_mismatch_is_refused():
    with pytest.raises(ValueError, match="shape"):
        stereo_loss(torch.zeros(1, 2, 2), make_batch(), LossConfig())


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"variant": "fgbg"}, "variant"),
        ({"lam": 1.5}, "lambda"),
        ({"lam": -0.1}, "lambda"),
        ({"beta": -1.0}, "beta"),
        ({"depth_min": 80.0, "depth_max": 80.0}, "depth_min < depth_max"),
        ({"depth_min": 0.0}, "depth_min"),
        ({"output_weights": ()}, "output_weights"),
        ({"output_weights": (0.5, -1.0)}, "output_weights"),
        ({"maxdisp": 0}, "maxdisp"),
    ],
)
def test_config_validation(kwargs, message):
    with pytest.raises(ValueError, match=message):
        LossConfig(**kwargs)


def test_config_takes_a_list_of_weights():
    assert LossConfig(output_weights=[0.7, 1.0]).output_weights == (0.7, 1.0)
