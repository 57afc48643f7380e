"""Trilinear upsampling of the cost volume as three 1D linear interpolations (matrix products).

Trilinear interpolation is separable: its weight at a voxel is the product of three 1D linear
weights. Applied one axis at a time as a product with a small (n_out, n_in) interpolation
matrix, it gives F.interpolate(mode="trilinear")'s result to float rounding, but its backward
is a matrix product too, where PyTorch's trilinear backward on the CPU scatters into the input
and was the largest single item of a paper training step after the convolutions (bench/README.md
section 8 times the whole step). The products run in float32 whatever the autocast context:
the soft-argmax that follows needs the cost at full precision.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def linear_interpolation_matrix(size_in: int, size_out: int, align_corners: bool,
                                device: torch.device | None = None) -> torch.Tensor:
    """(size_out, size_in) float32 matrix M with M @ v = F.interpolate(v, mode="linear").

    Taken from F.interpolate itself (applied to the identity), so its weights, including the
    border clamping of align_corners=False, are PyTorch's.
    """
    identity = torch.eye(size_in, device=device, dtype=torch.float32).unsqueeze(1)
    columns = F.interpolate(identity, size=size_out, mode="linear", align_corners=align_corners)
    return columns.squeeze(1).t().contiguous()


def upsample_trilinear(volume: torch.Tensor, size: tuple[int, int, int],
                       align_corners: bool) -> torch.Tensor:
    """(B, C, D, H, W) -> (B, C, *size) in float32, as F.interpolate(mode="trilinear")."""
    if volume.dim() != 5:
        raise ValueError(f"volume must be (B, C, D, H, W), got {tuple(volume.shape)}")
    out_depth, out_height, out_width = size
    along_depth = linear_interpolation_matrix(volume.shape[2], out_depth, align_corners,
                                              volume.device)
    with torch.autocast(device_type=volume.device.type, enabled=False):
        # The small axes first: the volume grows to its full size only in the last product.
        out = torch.einsum("Dd,bcdhw->bcDhw", along_depth, volume.float())
    return upsample_height_width(out, (out_height, out_width), align_corners)


def upsample_height_width(volume: torch.Tensor, size: tuple[int, int],
                          align_corners: bool) -> torch.Tensor:
    """(B, C, D, H, W) -> (B, C, D, *size) in float32: the bilinear part of the trilinear
    upsampling, each of the D levels on its own."""
    if volume.dim() != 5:
        raise ValueError(f"volume must be (B, C, D, H, W), got {tuple(volume.shape)}")
    out_height, out_width = size
    _, _, _, height, width = volume.shape
    device = volume.device
    along_height = linear_interpolation_matrix(height, out_height, align_corners, device)
    along_width = linear_interpolation_matrix(width, out_width, align_corners, device)
    with torch.autocast(device_type=device.type, enabled=False):
        out = torch.einsum("Hh,bcdhw->bcdHw", along_height, volume.float())
        out = torch.einsum("bcdHw,Ww->bcdHW", out, along_width)
    return out
