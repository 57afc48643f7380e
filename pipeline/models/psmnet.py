"""PSMNet (Chang & Chen, CVPR 2018), the network LR-PSMNet trains: stacked-hourglass and basic.

Module names and order are those of the original release (JiaRenChang/PSMNet, models/
stackhourglass.py and basic.py), so its published checkpoints load with strict=True:
`feature_extraction.*`, `dres0`..`dres4`, `classif1`..`classif3` (stacked) or `classify` (basic).

Two settings differ between the published checkpoints and models trained here:

- `align_corners`: the original calls `F.upsample` without it. It was written for PyTorch
  <= 0.3, which interpolated as align_corners=True, and its author confirmed True for later
  PyTorch (JiaRenChang/PSMNet issue #61). Use align_corners=True with published checkpoints;
  models trained here use the current PyTorch default, False (either works when training and
  inference agree).
- `negate_cost`: the PSMNet paper writes the regression as softmax(-c) (c a matching cost), but
  the released code, and so its checkpoints, use softmax(+c): the network learns a similarity
  instead, with the same accuracy (author, issue #48). Default False, as the code.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from pipeline.models.activation_checkpointing import checkpointed
from pipeline.models.cost_volume import build_concat_cost_volume
from pipeline.models.feature_extraction import FeatureExtraction
from pipeline.models.hourglass import Hourglass, convbn_3d
from pipeline.models.soft_argmax import upsampled_soft_argmax
from pipeline.models.upsampling import (
    linear_interpolation_matrix,
    upsample_height_width,
    upsample_trilinear,
)
from pipeline.models.volume_layout import ChannelsLastConv3d

VARIANTS = ("stackhourglass", "basic")
MAX_HOURGLASSES = 3
# The stacked variant downsamples the 1/4-resolution volume twice more (1/16 overall) and
# upsamples back with transposed convs: inputs must be divisible by 16, and maxdisp / 4 by 4.
STACKHOURGLASS_SIZE_MULTIPLE = 16
FEATURE_STRIDE = 4  # the cost volume lives at 1/4 resolution: maxdisp / 4 disparity levels


def check_settings(maxdisp: int, width: int, num_hourglasses: int, variant: str) -> None:
    """ValueError naming the setting when the network cannot be built with these."""
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
    size_multiple = STACKHOURGLASS_SIZE_MULTIPLE if variant == "stackhourglass" else 4
    if maxdisp <= 0 or maxdisp % size_multiple != 0:
        raise ValueError(f"maxdisp must be a positive multiple of {size_multiple} for the "
                         f"{variant} variant, got {maxdisp}")
    if width < 1:
        raise ValueError(f"width must be >= 1, got {width}")
    if not 1 <= num_hourglasses <= MAX_HOURGLASSES:
        raise ValueError(f"num_hourglasses must be 1..{MAX_HOURGLASSES}, got {num_hourglasses}")


def disparity_regression(probability: torch.Tensor) -> torch.Tensor:
    """Expected disparity sum_d d * p_d of a distribution (B, D, H, W) over d = 0..D-1."""
    levels = probability.shape[1]
    disparities = torch.arange(levels, device=probability.device, dtype=probability.dtype)
    return (probability * disparities.view(1, levels, 1, 1)).sum(dim=1)


def _classifier(channels: int) -> nn.Sequential:
    """3D conv head: aggregated volume (B, C, D, H, W) -> one cost per level (B, 1, D, H, W)."""
    return nn.Sequential(
        convbn_3d(channels, channels, 3, 1, 1), nn.ReLU(inplace=True),
        ChannelsLastConv3d(channels, 1, kernel_size=3, padding=1, stride=1, bias=False),
    )


def _residual_3d(channels: int) -> nn.Sequential:
    """Two 3x3x3 conv+BN; the caller adds the shortcut (dres1 .. dres4 of the original)."""
    return nn.Sequential(
        convbn_3d(channels, channels, 3, 1, 1), nn.ReLU(inplace=True),
        convbn_3d(channels, channels, 3, 1, 1),
    )


class PSMNet(nn.Module):
    """Pyramid stereo matching network: left, right (B, 3, H, W) -> disparity (B, H, W) in px.

    Training mode returns a tuple of disparity maps, one per hourglass for the stacked variant
    (three for the original), one for the basic variant; eval mode returns the final map.

    Args:
        maxdisp: number of full-resolution disparity levels 0..maxdisp-1 (original: 192).
            Multiple of 16 for the stacked variant, of 4 for the basic one.
        width: base channel count; 32 is the original, smaller values give small CI models.
        num_hourglasses: 1..3 hourglasses of the stacked variant (3 = original); the basic
            variant has none and ignores it.
        variant: "stackhourglass" (the paper's network) or "basic".
        align_corners: for the bilinear SPP and trilinear cost upsampling (see module doc).
        negate_cost: regress over softmax(-cost) instead of softmax(cost) (see module doc).
    """

    def __init__(self, maxdisp: int = 192, width: int = 32, num_hourglasses: int = 3,
                 variant: str = "stackhourglass", align_corners: bool = False,
                 negate_cost: bool = False):
        super().__init__()
        check_settings(maxdisp, width, num_hourglasses, variant)
        self.maxdisp = maxdisp
        self.variant = variant
        self.num_hourglasses = num_hourglasses if variant == "stackhourglass" else 0
        self.align_corners = align_corners
        self.negate_cost = negate_cost
        # a training-time memory setting, not part of the network: the trainer sets it from
        # runtime.activation_checkpointing (pipeline.models.activation_checkpointing)
        self.activation_checkpointing = False

        self.feature_extraction = FeatureExtraction(width, align_corners=align_corners)
        # The concatenated volume has 2 * width channels.
        self.dres0 = nn.Sequential(
            convbn_3d(2 * width, width, 3, 1, 1), nn.ReLU(inplace=True),
            convbn_3d(width, width, 3, 1, 1), nn.ReLU(inplace=True),
        )
        self.dres1 = _residual_3d(width)
        if variant == "stackhourglass":
            # Original names: hourglass k is dres{k+1}, its head classif{k}.
            for k in range(1, self.num_hourglasses + 1):
                setattr(self, f"dres{k + 1}", Hourglass(width))
            for k in range(1, self.num_hourglasses + 1):
                setattr(self, f"classif{k}", _classifier(width))
        else:
            self.dres2 = _residual_3d(width)
            self.dres3 = _residual_3d(width)
            self.dres4 = _residual_3d(width)
            self.classify = _classifier(width)

        self._init_weights()

    def _init_weights(self) -> None:
        # As the original: He-normal over fan-out for (non-transposed) convs, BN to identity.
        for module in self.modules():
            if isinstance(module, (nn.Conv2d, nn.Conv3d)):
                fan_out = math.prod(module.kernel_size) * module.out_channels
                nn.init.normal_(module.weight, mean=0.0, std=math.sqrt(2.0 / fan_out))
            elif isinstance(module, (nn.BatchNorm2d, nn.BatchNorm3d)):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)

    def _check_inputs(self, left: torch.Tensor, right: torch.Tensor) -> None:
        if left.dim() != 4 or left.shape[1] != 3 or left.shape != right.shape:
            raise ValueError(f"left and right must be (B, 3, H, W) of one shape, got "
                             f"{tuple(left.shape)} and {tuple(right.shape)}")
        height, width = left.shape[-2:]
        if self.variant == "stackhourglass" and (height % STACKHOURGLASS_SIZE_MULTIPLE
                                                 or width % STACKHOURGLASS_SIZE_MULTIPLE):
            raise ValueError(f"input size {height}x{width} is not a multiple of "
                             f"{STACKHOURGLASS_SIZE_MULTIPLE}: pad it, e.g. with "
                             "pipeline.models.predict_full_image")

    def _run(self, block, *inputs):
        """block(*inputs); checkpointed when training with activation checkpointing on."""
        if self.activation_checkpointing and self.training and torch.is_grad_enabled():
            return checkpointed(self, block, *inputs)
        return block(*inputs)

    def _aggregate_stacked(self, cost0: torch.Tensor) -> list[torch.Tensor]:
        """Costs (B, 1, D/4, H/4, W/4) after each hourglass; each head adds the previous cost."""
        out, pre1, post = self._run(self.dres2, cost0, None, None)
        out = out + cost0
        cost = self._run(self.classif1, out)
        costs = [cost]
        for k in range(2, self.num_hourglasses + 1):
            # As the original: every later hourglass takes the FIRST hourglass's `pre` as its
            # `presqu` and the previous hourglass's `post` as its `postsqu`.
            out, _, post = self._run(getattr(self, f"dres{k + 1}"), out, pre1, post)
            out = out + cost0
            cost = self._run(getattr(self, f"classif{k}"), out) + cost
            costs.append(cost)
        return costs

    def _aggregate_basic(self, cost0: torch.Tensor) -> list[torch.Tensor]:
        for block in (self.dres2, self.dres3, self.dres4):
            cost0 = self._run(block, cost0) + cost0
        return [self._run(self.classify, cost0)]

    def _first_aggregation(self, left_features: torch.Tensor,
                           right_features: torch.Tensor) -> torch.Tensor:
        """The cost volume through dres0 and dres1 (B, C, D/4, H/4, W/4)."""
        # channels-last on the CPU from the start (volume_layout); every later volume is kept
        # so by the convolutions
        on_cpu = left_features.device.type == "cpu"
        cost = build_concat_cost_volume(left_features, right_features,
                                        self.maxdisp // FEATURE_STRIDE, channels_last=on_cpu)
        cost0 = self.dres0(cost)
        return self.dres1(cost0) + cost0

    def _cost_to_disparity(self, cost: torch.Tensor, height: int, width: int) -> torch.Tensor:
        """Cost (B, 1, D/4, H/4, W/4) -> trilinear to (maxdisp, H, W) -> soft-argmax (B, H, W)."""
        # Upsampled and soft-maxed in float32: under autocast a half-precision cost loses
        # sub-pixel precision.
        if self.negate_cost:
            cost = -cost
        if torch.is_grad_enabled() and cost.requires_grad:
            # training: the full-resolution volume is made a band of rows at a time and not
            # kept for the backward (soft_argmax); the result is the same to float rounding
            cost = upsample_height_width(cost, (height, width), self.align_corners).squeeze(1)
            along_depth = linear_interpolation_matrix(cost.shape[1], self.maxdisp,
                                                      self.align_corners, cost.device)
            return upsampled_soft_argmax(cost, along_depth)
        cost = upsample_trilinear(cost, (self.maxdisp, height, width), self.align_corners)
        return disparity_regression(F.softmax(cost.squeeze(1), dim=1))

    def forward(self, left: torch.Tensor, right: torch.Tensor):
        self._check_inputs(left, right)
        height, width = left.shape[-2:]
        left_features = self._run(self.feature_extraction, left)
        right_features = self._run(self.feature_extraction, right)
        cost0 = self._run(self._first_aggregation, left_features, right_features)
        if self.variant == "stackhourglass":
            costs = self._aggregate_stacked(cost0)
        else:
            costs = self._aggregate_basic(cost0)

        if self.training:
            return tuple(self._run(self._cost_to_disparity, c, height, width) for c in costs)
        return self._cost_to_disparity(costs[-1], height, width)
