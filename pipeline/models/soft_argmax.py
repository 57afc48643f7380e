"""The soft-argmax of a cost upsampled along disparity, a band of rows at a time.

At the paper's size the full-resolution cost of one head is maxdisp x H x W = 192 x 256 x 512
floats (100 MB), and autograd keeps several such volumes per head for the backward (the
upsampled cost, its softmax, their product with the disparities). The softmax and the
regression over them were the largest item of a training step after the convolutions
(docs/WHAT-WE-TRIED.md). Here the upsampling along disparity, the softmax and the
expectation are done together on bands of rows small enough to stay in cache, and the backward
recomputes each band instead of keeping it: what is kept is the cost at maxdisp / 4 levels
(already at full height and width, a quarter of the full volume) and the disparity map.

The gradient is the softmax's own: for E = sum_d d p_d with p = softmax(c),
dE / dc_d = p_d (d - E). The result equals softmax + disparity_regression of the upsampled
volume to float rounding (tests/test_psmnet.py).
"""

from __future__ import annotations

import torch

# Full-resolution values per band (rows x width x maxdisp): a few MB, so a band's logits,
# probabilities and gradient stay in cache.
BAND_ELEMENTS = 1 << 20


class _BandedSoftArgmax(torch.autograd.Function):
    """cost (R, W, d) levels-last, along_depth (D, d) -> expected disparity (R, W), computed
    and differentiated a band of rows at a time. The levels are the last, contiguous axis, so
    the upsampling is one matrix product per band and the softmax runs along memory."""

    @staticmethod
    def forward(ctx, cost: torch.Tensor, along_depth: torch.Tensor,
                band_elements: int) -> torch.Tensor:
        disparities = torch.arange(along_depth.shape[0], device=cost.device, dtype=cost.dtype)
        expected = cost.new_empty(cost.shape[:2])
        for band in bands(cost, along_depth, band_elements):
            expected[band] = probabilities(cost[band], along_depth) @ disparities
        ctx.save_for_backward(cost, along_depth, expected)
        ctx.band_elements = band_elements
        return expected

    @staticmethod
    def backward(ctx, grad_expected: torch.Tensor):
        cost, along_depth, expected = ctx.saved_tensors
        disparities = torch.arange(along_depth.shape[0], device=cost.device, dtype=cost.dtype)
        grad_cost = torch.empty_like(cost)
        # a backward called inside an autocast context must not cast the recomputation
        with torch.autocast(device_type=cost.device.type, enabled=False):
            for band in bands(cost, along_depth, ctx.band_elements):
                # dE / dlogit_d = p_d (d - E), times the incoming gradient
                grad_logits = disparities - expected[band].unsqueeze(-1)
                grad_logits.mul_(probabilities(cost[band], along_depth))
                grad_logits.mul_(grad_expected[band].unsqueeze(-1).to(cost.dtype))
                grad_cost[band] = grad_logits @ along_depth
        return grad_cost, None, None


def bands(cost: torch.Tensor, along_depth: torch.Tensor, band_elements: int) -> list[slice]:
    """Slices of cost's rows, each band about `band_elements` full-resolution values."""
    rows, width, _ = cost.shape
    step = max(1, band_elements // (width * along_depth.shape[0]))
    return [slice(top, top + step) for top in range(0, rows, step)]


def probabilities(cost_band: torch.Tensor, along_depth: torch.Tensor) -> torch.Tensor:
    """(rows, W, d) -> softmax over the D upsampled levels, (rows, W, D)."""
    return torch.softmax(cost_band @ along_depth.t(), dim=-1)


def upsampled_soft_argmax(cost: torch.Tensor, along_depth: torch.Tensor,
                          band_elements: int = BAND_ELEMENTS) -> torch.Tensor:
    """sum_d d * softmax(along_depth @ cost)_d over the levels d = 0..D-1, in float32.

    cost: (B, d, H, W), the cost at d levels, already at full height and width;
    along_depth: (D, d), the linear interpolation from d to D levels
    (upsampling.linear_interpolation_matrix). Returns the disparity map (B, H, W).
    """
    if cost.dim() != 4 or along_depth.dim() != 2 or along_depth.shape[1] != cost.shape[1]:
        raise ValueError(f"need cost (B, d, H, W) and along_depth (D, d), got "
                         f"{tuple(cost.shape)} and {tuple(along_depth.shape)}")
    batch, levels, height, width = cost.shape
    with torch.autocast(device_type=cost.device.type, enabled=False):
        levels_last = cost.float().permute(0, 2, 3, 1).reshape(batch * height, width, levels)
        expected = _BandedSoftArgmax.apply(levels_last, along_depth.float(), band_elements)
    return expected.view(batch, height, width)
