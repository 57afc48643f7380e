"""The network's input convention and full-image inference.

`normalize_image` is PSMNet's input normalisation (ImageNet mean/std), shared by training
(pipeline.datasets.training), evaluation, prediction and export. `predict_full_image` pads to
the network's size multiple, predicts and crops back; `predict_disparity` does it for one RGB
pair as numpy.

Padding follows the original KITTI submission code (JiaRenChang/PSMNet, submission.py): zeros
added at the top and on the right of the normalised images, then cut off the prediction. The
right is the safe side to pad: a left-image pixel at x matches x - d in the right image, so
columns added on the right never stand in for a real match; top rows change nothing either.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pipeline.runtime import autocast

# ImageNet statistics of RGB images scaled to [0, 1]: PSMNet's input normalisation.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def normalize_image(rgb: np.ndarray) -> torch.Tensor:
    """H x W x 3 uint8 RGB -> (3, H, W) float32, ImageNet mean/std normalised."""
    image = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float() / 255.0
    mean = torch.tensor(IMAGENET_MEAN, dtype=torch.float32).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD, dtype=torch.float32).view(3, 1, 1)
    return (image - mean) / std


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
                       multiple: int = 16, precision: str = "fp32") -> torch.Tensor:
    """Disparity (B, H, W) of normalised images (B, 3, H, W) of any size.

    Runs the model in eval mode under torch.no_grad on the inputs' device, at `precision`
    (pipeline.runtime: fp32, or bf16 / fp16 autocast), and puts the model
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
        with torch.no_grad(), autocast(precision, left.device):
            disparity = model(left_padded, right_padded)
    finally:
        model.train(was_training)
    return disparity[:, top:top + height, :width]


def predict_disparity(model: nn.Module, left_rgb: np.ndarray, right_rgb: np.ndarray,
                      device: torch.device, precision: str = "fp32") -> np.ndarray:
    """Disparity (px) of one H x W x 3 uint8 RGB pair as H x W float32 numpy, any image size."""
    left = normalize_image(left_rgb).unsqueeze(0).to(device)
    right = normalize_image(right_rgb).unsqueeze(0).to(device)
    disparity = predict_full_image(model, left, right, precision=precision)
    return disparity[0].float().cpu().numpy()
