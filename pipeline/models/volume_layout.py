"""The cost volume's memory layout on the CPU: channels-last, from the first 3D convolution on.

oneDNN's 3D convolutions, plain and transposed, run up to 2x faster forward + backward on
channels-last volumes than on the default layout on the CPU (1.1-2.0x per layer of the paper
network, bench/README.md section 17), and they keep that layout from input to output. PyTorch does not always call them: at batch 1 it
runs volumes with batch x channels x depth x height <= 20480 through its own kernel ("native is
faster" there, ATen's use_mkldnn), which returns the default layout, and every convolution after
it would then run on that slower layout (at the paper's size the 1/16 volume of each hourglass
did so, and with it the rest of the network). So the convolutions of the aggregation put their
output back into channels-last. The layout changes no value beyond rounding; CUDA keeps the
default layout (not measured there).

The two classes are nn.Conv3d and nn.ConvTranspose3d with that one step added: the same
parameters under the same names, so checkpoints load into them unchanged.
"""

from __future__ import annotations

import torch
from torch import nn


def channels_last_on_cpu(volume: torch.Tensor) -> torch.Tensor:
    """A volume (B, C, D, H, W) in channels-last layout on the CPU; a no-op when it already is."""
    if volume.device.type == "cpu":
        return volume.contiguous(memory_format=torch.channels_last_3d)
    return volume


class ChannelsLastConv3d(nn.Conv3d):
    """nn.Conv3d whose output is channels-last on the CPU."""

    def forward(self, volume: torch.Tensor) -> torch.Tensor:
        return channels_last_on_cpu(super().forward(volume))


class ChannelsLastConvTranspose3d(nn.ConvTranspose3d):
    """nn.ConvTranspose3d whose output is channels-last on the CPU."""

    def forward(self, volume: torch.Tensor, output_size=None) -> torch.Tensor:
        return channels_last_on_cpu(super().forward(volume, output_size))
