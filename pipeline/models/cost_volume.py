"""PSMNet's concatenation cost volume at 1/4 resolution.

For disparity level d the volume holds, at column x, the left feature at x next to the right
feature at x - d; columns x < d (no partner in the right image) are zero in both halves.
Result: (B, 2C, D, H, W) for features (B, C, H, W).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def build_concat_cost_volume(left: torch.Tensor, right: torch.Tensor,
                             num_levels: int, channels_last: bool = False) -> torch.Tensor:
    """Concatenation cost volume (B, 2C, num_levels, H, W), built without a loop over levels.

    The right features, zero-padded by num_levels - 1 columns on the left, are cut into
    num_levels overlapping windows of width W with `unfold` (a strided view): window j is the
    right image shifted by num_levels - 1 - j columns. The original writes each level in place
    in a Python loop, whose backward is far slower (docs/WHAT-WE-TRIED.md).

    With `channels_last` the volume is written in channels-last layout (memory order B, L, H,
    W, 2C), the layout the 3D convolutions take on the CPU (volume_layout), instead of being
    written in the default layout and copied once more; the values are the same.
    """
    if left.shape != right.shape or left.dim() != 4:
        raise ValueError(f"left and right features must be (B, C, H, W) of one shape, got "
                         f"{tuple(left.shape)} and {tuple(right.shape)}")
    if num_levels < 1:
        raise ValueError(f"num_levels must be >= 1, got {num_levels}")
    width = left.shape[-1]

    padded = F.pad(right, (num_levels - 1, 0))                 # (B, C, H, W + L - 1)
    windows = padded.unfold(dimension=3, size=width, step=1)   # (B, C, H, L, W)
    # Window j is the shift by L - 1 - j: flip so that index d is the shift by d.
    right_shifted = windows.flip(3).permute(0, 1, 3, 2, 4)     # (B, C, L, H, W)

    levels = torch.arange(num_levels, device=left.device).view(num_levels, 1)
    columns = torch.arange(width, device=left.device).view(1, width)
    has_partner = (columns >= levels).to(left.dtype)           # (L, W)

    if channels_last:
        # every piece with channels moved last: (B, L, H, W, C)
        left_repeated = left.permute(0, 2, 3, 1).unsqueeze(1) * has_partner.view(
            1, num_levels, 1, width, 1)
        volume = torch.cat([left_repeated, right_shifted.permute(0, 2, 3, 4, 1)], dim=4)
        return volume.permute(0, 4, 1, 2, 3)                   # (B, 2C, L, H, W), a view
    left_repeated = left.unsqueeze(2) * has_partner.view(1, 1, num_levels, 1, width)
    return torch.cat([left_repeated, right_shifted], dim=1).contiguous()


def build_concat_cost_volume_loop(left: torch.Tensor, right: torch.Tensor,
                                  num_levels: int) -> torch.Tensor:
    """Reference: the original's construction, one in-place slice write per level.

    Used only by the tests (equality with the vectorised build) and bench/bench_training_step.py.
    """
    batch, channels, height, width = left.shape
    cost = left.new_zeros(batch, 2 * channels, num_levels, height, width)
    for d in range(num_levels):
        if d == 0:
            cost[:, :channels, 0] = left
            cost[:, channels:, 0] = right
        else:
            cost[:, :channels, d, :, d:] = left[:, :, :, d:]
            cost[:, channels:, d, :, d:] = right[:, :, :, :-d]
    return cost
