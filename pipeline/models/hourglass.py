"""3D cost-aggregation blocks: conv+BN and PSMNet's hourglass (encoder-decoder).

Names and order follow the original release (JiaRenChang/PSMNet, models/stackhourglass.py).
The convolutions keep the volume channels-last on the CPU (pipeline.models.volume_layout).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from pipeline.models.volume_layout import ChannelsLastConv3d, ChannelsLastConvTranspose3d


def convbn_3d(in_channels: int, out_channels: int, kernel_size: int, stride: int,
              padding: int) -> nn.Sequential:
    """Conv3d (no bias) + BatchNorm3d."""
    return nn.Sequential(
        ChannelsLastConv3d(in_channels, out_channels, kernel_size=kernel_size, stride=stride,
                           padding=padding, bias=False),
        nn.BatchNorm3d(out_channels),
    )


class Hourglass(nn.Module):
    """1/4 -> 1/8 -> 1/16 -> 1/8 -> 1/4 of the cost volume, with skip links between hourglasses.

    `forward(x, presqu, postsqu)` returns (out, pre, post). `pre` (1/8, before the second
    downsampling) and `post` (1/8, after the first upsampling) feed the next hourglass: its
    `pre` adds the previous `post`, its `post` adds `presqu` (or its own `pre` for the first).
    Every dimension of x (disparity, height, width at 1/4) must be divisible by 4.
    """

    def __init__(self, channels: int):
        super().__init__()
        wide = 2 * channels
        self.conv1 = nn.Sequential(convbn_3d(channels, wide, 3, 2, 1), nn.ReLU(inplace=True))
        self.conv2 = convbn_3d(wide, wide, 3, 1, 1)
        self.conv3 = nn.Sequential(convbn_3d(wide, wide, 3, 2, 1), nn.ReLU(inplace=True))
        self.conv4 = nn.Sequential(convbn_3d(wide, wide, 3, 1, 1), nn.ReLU(inplace=True))
        self.conv5 = nn.Sequential(
            ChannelsLastConvTranspose3d(wide, wide, kernel_size=3, padding=1, output_padding=1,
                                        stride=2, bias=False),
            nn.BatchNorm3d(wide),
        )
        self.conv6 = nn.Sequential(
            ChannelsLastConvTranspose3d(wide, channels, kernel_size=3, padding=1,
                                        output_padding=1, stride=2, bias=False),
            nn.BatchNorm3d(channels),
        )

    def forward(self, x: torch.Tensor, presqu: torch.Tensor | None,
                postsqu: torch.Tensor | None):
        pre = self.conv2(self.conv1(x))                       # 1/8
        pre = F.relu(pre if postsqu is None else pre + postsqu)

        out = self.conv4(self.conv3(pre))                     # 1/16
        skip = pre if presqu is None else presqu
        post = F.relu(self.conv5(out) + skip)                 # 1/8

        out = self.conv6(post)                                # 1/4
        return out, pre, post
