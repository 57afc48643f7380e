"""Memory layout on the CPU: channels-last images and cost volumes, from the first convolution on.

oneDNN's 3D convolutions, plain and transposed, run up to 2x faster forward + backward on
channels-last volumes than on the default layout on the CPU (1.1-2.0x per layer of the paper
network, docs/WHAT-WE-TRIED.md), and they keep that layout from input to output. PyTorch
does not always call them: at batch 1 it runs volumes with batch x channels x depth x height
<= 20480 through its own kernel ("native is faster" there, ATen's use_mkldnn), which returns
the default layout, and every convolution after it would then run on that slower layout (at
the paper's size the 1/16 volume of each hourglass did so, and with it the rest of the
network). So the convolutions of the aggregation put their output back into channels-last.
The layout changes no value beyond rounding; CUDA keeps the default layout (not measured
there).

The same rule costs its small volumes more than the layout: PyTorch's own kernel ran the 1/16
volume's Conv3d 64->64 at 18 % and ConvTranspose3d at 13 % of the machine's matmul rate
(section 17). Width is not in ATen's product, so where a volume falls under the rule only for
its depth and height, the convolutions run it with its depth and width axes swapped (the
kernel, stride, padding and dilation swapped alike): the same convolution, run by oneDNN
(docs/WHAT-WE-TRIED.md).

The 2D feature extractor runs channels-last too where the CPU has AVX-512: there the paper
network's training step under bf16 ran 1.14x faster so, in fp32 no difference was shown
(docs/WHAT-WE-TRIED.md). On a CPU with AVX2 only, oneDNN's weight gradient of a
channels-last 2D convolution runs a slower kernel and the extractor's forward + backward took
1.40x longer channels-last (section 22), so there it keeps the default layout. Its features are
returned channels-last on the CPU either way, so that the concatenation volume is written in
channels-last layout at once (cost_volume) instead of being copied into it.

The two classes are nn.Conv3d and nn.ConvTranspose3d with these steps added: the same
parameters under the same names, so checkpoints load into them unchanged.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

# ATen's use_mkldnn (aten/src/ATen/native/Convolution.cpp): a float32 CPU input at batch 1 with
# batch * channels * depth * height at most this goes to PyTorch's own kernel, not oneDNN.
NATIVE_KERNEL_LIMIT = 20480
# (B, C, D, H, W) <-> (B, C, W, H, D); also a weight's (out, in, kD, kH, kW) axes
SWAP_DEPTH_WIDTH = (0, 1, 4, 3, 2)


def channels_last_on_cpu(tensor: torch.Tensor) -> torch.Tensor:
    """Images (B, C, H, W) or a volume (B, C, D, H, W) in channels-last layout on the CPU; a
    no-op when it already is."""
    if tensor.device.type == "cpu":
        layout = torch.channels_last if tensor.dim() == 4 else torch.channels_last_3d
        return tensor.contiguous(memory_format=layout)
    return tensor


def channels_last_2d_pays(device: torch.device, capability: str | None = None) -> bool:
    """Whether the 2D feature extractor runs channels-last: on a CPU whose ATen capability
    (`torch.backends.cpu.get_cpu_capability()`, or `capability`) is AVX-512, where oneDNN has
    fast channels-last 2D kernels forward and backward; not on AVX2-only CPUs (see the module's
    doc), other CPUs (not measured) or CUDA."""
    if device.type != "cpu":
        return False
    if capability is None:
        capability = torch.backends.cpu.get_cpu_capability()
    return capability.startswith("AVX512")


def swap_gets_onednn(volume: torch.Tensor) -> bool:
    """Whether PyTorch would give this volume its own kernel and would not with depth and
    width swapped (float32 on the CPU, batch 1, outside autocast)."""
    batch, channels, depth, height, width = volume.shape
    return (volume.device.type == "cpu" and volume.dtype == torch.float32
            and not torch.is_autocast_enabled("cpu") and batch == 1
            and batch * channels * depth * height <= NATIVE_KERNEL_LIMIT
            < batch * channels * width * height)


def swapped(values: tuple) -> tuple:
    """A module's per-axis (depth, height, width) setting for the swapped axes."""
    return tuple(reversed(values))


class ChannelsLastConv3d(nn.Conv3d):
    """nn.Conv3d whose output is channels-last on the CPU, run by oneDNN where PyTorch would
    not (see the module's doc)."""

    def forward(self, volume: torch.Tensor) -> torch.Tensor:
        if self.padding_mode == "zeros" and not isinstance(self.padding, str) \
                and swap_gets_onednn(volume):
            out = F.conv3d(volume.permute(SWAP_DEPTH_WIDTH), self.weight.permute(SWAP_DEPTH_WIDTH),
                           self.bias, swapped(self.stride), swapped(self.padding),
                           swapped(self.dilation), self.groups).permute(SWAP_DEPTH_WIDTH)
        else:
            out = super().forward(volume)
        return channels_last_on_cpu(out)


class ChannelsLastConvTranspose3d(nn.ConvTranspose3d):
    """nn.ConvTranspose3d whose output is channels-last on the CPU, run by oneDNN where PyTorch
    would not (see the module's doc)."""

    def forward(self, volume: torch.Tensor, output_size=None) -> torch.Tensor:
        if output_size is None and swap_gets_onednn(volume):
            out = F.conv_transpose3d(
                volume.permute(SWAP_DEPTH_WIDTH), self.weight.permute(SWAP_DEPTH_WIDTH),
                self.bias, swapped(self.stride), swapped(self.padding),
                swapped(self.output_padding), self.groups,
                swapped(self.dilation)).permute(SWAP_DEPTH_WIDTH)
        else:
            out = super().forward(volume, output_size)
        return channels_last_on_cpu(out)
