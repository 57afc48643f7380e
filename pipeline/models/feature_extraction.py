"""PSMNet's 2D feature extractor: a residual CNN at 1/4 resolution plus spatial pyramid pooling.

Layer order, shapes and attribute names follow the original release (JiaRenChang/PSMNet,
models/submodule.py), so its state_dict keys (`firstconv.0.0.weight`, `layer2.0.downsample.0.
weight`, `branch1.1.0.weight`, `lastconv.2.weight`, ...) are unchanged. `width` scales every
channel count; width=32 is the original network.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from pipeline.models.volume_layout import channels_last_2d_pays, channels_last_on_cpu

# Pooling windows of the four SPP branches at 1/4 resolution, branch1 to branch4 (original).
SPP_POOL_SIZES = (64, 32, 16, 8)


def smallest_pooled_map(height: int, width: int) -> int:
    """Values per channel and image in the smallest SPP branch output for a height x width
    input (features at ceil(1/4), windows clamped as ClampedAvgPool2d does). BatchNorm in
    training needs more than one value per channel in the batch: a 1x1 map at batch 1 fails."""
    feature_height, feature_width = -(-height // 4), -(-width // 4)
    return min((feature_height // min(size, feature_height))
               * (feature_width // min(size, feature_width)) for size in SPP_POOL_SIZES)


def keep_layout(tensor: torch.Tensor) -> torch.Tensor:
    return tensor


def convbn(in_channels: int, out_channels: int, kernel_size: int, stride: int, padding: int,
           dilation: int) -> nn.Sequential:
    """Conv2d (no bias) + BatchNorm2d; a dilated conv pads by its dilation to keep the size."""
    padding = dilation if dilation > 1 else padding
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, kernel_size=kernel_size, stride=stride,
                  padding=padding, dilation=dilation, bias=False),
        nn.BatchNorm2d(out_channels),
    )


class BasicBlock(nn.Module):
    """Residual block of two 3x3 conv+BN; no ReLU after the sum, as in the original."""

    def __init__(self, in_channels: int, channels: int, stride: int,
                 downsample: nn.Module | None, dilation: int):
        super().__init__()
        self.conv1 = nn.Sequential(convbn(in_channels, channels, 3, stride, 1, dilation),
                                   nn.ReLU(inplace=True))
        self.conv2 = convbn(channels, channels, 3, 1, 1, dilation)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.conv2(self.conv1(x))
        shortcut = x if self.downsample is None else self.downsample(x)
        return out + shortcut


class SubsampledPointwiseConv2d(nn.Conv2d):
    """A 1x1 nn.Conv2d with a stride, run as the stride-1 convolution of every stride-th pixel:
    the same values, the same parameters.

    On channels-last inputs with few channels, oneDNN's weight gradient of the strided 1x1
    convolution corrupts memory and crashes the process (torch 2.14.1 on the CPU: 3 to 12
    input and 8 or 16 output channels, as the default network's width 8 has; bench/README.md
    section 20); its stride-1 form does not.
    """

    def __init__(self, in_channels: int, out_channels: int, stride: int):
        super().__init__(in_channels, out_channels, kernel_size=1, stride=stride, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        row_step, column_step = self.stride
        return F.conv2d(x[:, :, ::row_step, ::column_step], self.weight, self.bias)


def make_residual_layer(in_channels: int, channels: int, num_blocks: int, stride: int,
                        dilation: int) -> nn.Sequential:
    """`num_blocks` BasicBlocks; the first one strides and gets a 1x1 conv shortcut if needed."""
    downsample = None
    if stride != 1 or in_channels != channels:
        downsample = nn.Sequential(
            SubsampledPointwiseConv2d(in_channels, channels, stride=stride),
            nn.BatchNorm2d(channels),
        )
    blocks = [BasicBlock(in_channels, channels, stride, downsample, dilation)]
    for _ in range(1, num_blocks):
        blocks.append(BasicBlock(channels, channels, 1, None, dilation))
    return nn.Sequential(*blocks)


class ClampedAvgPool2d(nn.Module):
    """Average pooling with window = stride = `size`, the window clamped to the input size.

    The original pools a fixed 64x64 window, which fails on features smaller than 64 px (inputs
    below 256 px). Clamping each side to the feature size leaves the original untouched
    wherever it worked and turns an oversized window into a pool over that whole side, so small
    training crops (64x128 input -> 16x32 features) work too. A branch pooled down to 1x1
    feeds BatchNorm one value per channel and image, which training mode refuses at batch 1
    (the original has the same limit at 256x256): pipeline.engine.training_loader's
    process_batch_size refuses that batch before training.
    """

    def __init__(self, size: int):
        super().__init__()
        self.size = size

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        window = (min(self.size, x.shape[-2]), min(self.size, x.shape[-1]))
        return F.avg_pool2d(x, kernel_size=window, stride=window)

    def extra_repr(self) -> str:
        return f"size={self.size}"


class FeatureExtraction(nn.Module):
    """Image (B, 3, H, W) -> matching features (B, width, ceil(H/4), ceil(W/4))."""

    def __init__(self, width: int = 32, align_corners: bool = False):
        super().__init__()
        self.align_corners = align_corners
        self.firstconv = nn.Sequential(
            convbn(3, width, 3, 2, 1, 1), nn.ReLU(inplace=True),  # 1/2 resolution
            convbn(width, width, 3, 1, 1, 1), nn.ReLU(inplace=True),
            convbn(width, width, 3, 1, 1, 1), nn.ReLU(inplace=True),
        )
        self.layer1 = make_residual_layer(width, width, 3, stride=1, dilation=1)
        self.layer2 = make_residual_layer(width, 2 * width, 16, stride=2, dilation=1)  # 1/4
        self.layer3 = make_residual_layer(2 * width, 4 * width, 3, stride=1, dilation=1)
        self.layer4 = make_residual_layer(4 * width, 4 * width, 3, stride=1, dilation=2)

        # branch1 pools 64x64 ... branch4 pools 8x8; each squeezes 4*width channels to width.
        for index, pool_size in enumerate(SPP_POOL_SIZES, start=1):
            branch = nn.Sequential(ClampedAvgPool2d(pool_size),
                                   convbn(4 * width, width, 1, 1, 0, 1),
                                   nn.ReLU(inplace=True))
            setattr(self, f"branch{index}", branch)

        # Input: layer2 (2w) + layer4 (4w) + four branches (w each) = 10w channels.
        self.lastconv = nn.Sequential(
            convbn(10 * width, 4 * width, 3, 1, 1, 1), nn.ReLU(inplace=True),
            nn.Conv2d(4 * width, width, kernel_size=1, padding=0, stride=1, bias=False),
        )

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        # channels-last on CPUs where that pays (volume_layout); every layer after the first
        # keeps the layout
        to_conv_layout = channels_last_on_cpu if channels_last_2d_pays(image.device) else keep_layout
        out = self.layer1(self.firstconv(to_conv_layout(image)))
        out_raw = self.layer2(out)
        out_skip = self.layer4(self.layer3(out_raw))

        size = out_skip.shape[-2:]
        pooled = []
        # Concatenation order of the original: branch4, branch3, branch2, branch1.
        for branch in (self.branch4, self.branch3, self.branch2, self.branch1):
            pooled.append(F.interpolate(branch(out_skip), size=size, mode="bilinear",
                                        align_corners=self.align_corners))
        # the pooled maps of 1x1 pooling windows may come back in the default layout, and then
        # so does the concatenation
        features = to_conv_layout(torch.cat([out_raw, out_skip, *pooled], dim=1))
        # channels-last on the CPU in either case: the cost volume is written from them in
        # the 3D convolutions' layout (a no-op where the convolutions ran channels-last)
        return channels_last_on_cpu(self.lastconv(features))
