"""Full-image inference: pad to the network's size multiple, predict, crop back.

Padding follows the original KITTI submission code (JiaRenChang/PSMNet, submission.py): zeros
added at the top and on the right of the normalised images, then cut off the prediction. The
right is the safe side to pad: a left-image pixel at x matches x - d in the right image, so
columns added on the right never stand in for a real match; top rows change nothing either.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def pad_to_multiple(images: torch.Tensor, multiple: int) -> tuple[torch.Tensor, int, int]:
    """Zero-pad (B, C, H, W) at the top and on the right to multiples of `multiple`.

    Returns the padded images, the rows added at the top and the columns added on the right.
    """
    height, width = images.shape[-2:]
    top = -height % multiple
    right = -width % multiple
    # F.pad's order for the last two dims: (left, right, top, bottom).
    return F.pad(images, (0, right, top, 0)), top, right


def predict_full_image(model: nn.Module, left: torch.Tensor, right: torch.Tensor,
                       multiple: int = 16) -> torch.Tensor:
    """Disparity (B, H, W) of normalised images (B, 3, H, W) of any size.

    Runs the model in eval mode under torch.no_grad on the inputs' device, and puts the model
    back into the mode it was in. no_grad rather than inference_mode: the result is an ordinary
    tensor that callers may modify in place (masking invalid pixels, say).
    """
    if left.dim() != 4 or left.shape != right.shape:
        raise ValueError(f"left and right must be (B, 3, H, W) of one shape, got "
                         f"{tuple(left.shape)} and {tuple(right.shape)}")
    if multiple < 1:
        raise ValueError(f"multiple must be >= 1, got {multiple}")
    height, width = left.shape[-2:]
    left_padded, top, _ = pad_to_multiple(left, multiple)
    right_padded, _, _ = pad_to_multiple(right, multiple)

    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            disparity = model(left_padded, right_padded)
    finally:
        model.train(was_training)
    return disparity[:, top:top + height, :width]
