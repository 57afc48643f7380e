"""Mask R-CNN detectors, always built offline, and their weights.

Architectures (`ARCHS`):

- "resnet50_fpn": torchvision's Mask R-CNN v1 (the paper's off-the-shelf detector).
- "resnet50_fpn_v2": torchvision's improved Mask R-CNN (Li et al. 2021 recipe).
- "resnet18_fpn_light": a ResNet-18 FPN with small heads for CPU use and training from scratch
  here. Shrinking the backbone alone helps little on a CPU, the standard heads dominate, so
  this one also has a 64-channel FPN, a 256-d box head, a thin mask head and fewer proposals.

Weights: "coco" (torchvision's COCO file, read from torch's checkpoint cache, never
downloaded), a local checkpoint path (a `save_detector` file or a bare state_dict), or None
(random init, for training from scratch). Models are built with `weights=None,
weights_backbone=None` and loaded afterwards, so nothing is ever fetched from the network.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import torch
from torch import nn
from torchvision.models import resnet18, resnet50
from torchvision.models.detection.backbone_utils import BackboneWithFPN, _resnet_fpn_extractor
from torchvision.models.detection.faster_rcnn import (
    FastRCNNConvFCHead,
    FastRCNNPredictor,
    TwoMLPHead,
)
from torchvision.models.detection.mask_rcnn import (
    MaskRCNN,
    MaskRCNN_ResNet50_FPN_V2_Weights,
    MaskRCNN_ResNet50_FPN_Weights,
    MaskRCNNHeads,
    MaskRCNNPredictor,
)
from torchvision.models.detection.rpn import AnchorGenerator, RPNHead
from torchvision.ops import MultiScaleRoIAlign
from torchvision.ops.feature_pyramid_network import LastLevelMaxPool
from torchvision.ops.misc import FrozenBatchNorm2d

from pipeline.checkpoint_files import atomic_torch_save
from pipeline.errors import UserError
from pipeline.fingerprint import file_sha256

ARCHS = ("resnet50_fpn", "resnet50_fpn_v2", "resnet18_fpn_light")

# File names of torchvision's COCO weights, as torchvision names them in its cache.
COCO_WEIGHTS = {
    "resnet50_fpn": MaskRCNN_ResNet50_FPN_Weights.COCO_V1,
    "resnet50_fpn_v2": MaskRCNN_ResNet50_FPN_V2_Weights.COCO_V1,
}

CHECKPOINT_FORMAT_VERSION = 1

# Light detector sizes. Anchors start at 8 px: far vehicles in 128-px-high images are tiny.
LIGHT_FPN_CHANNELS = 64
LIGHT_BOX_HEAD_DIM = 256
LIGHT_MASK_HEAD_LAYERS = (64, 64)
LIGHT_ANCHOR_SIZES = (8, 16, 32, 64, 128)
ANCHOR_ASPECT_RATIOS = (0.5, 1.0, 2.0)


class MissingWeightsError(UserError, FileNotFoundError):
    """Pretrained weights are not on disk (this project never downloads them)."""


def coco_weights_path(arch: str) -> Path:
    """Where torch's checkpoint cache keeps torchvision's COCO weights for `arch`."""
    if arch not in COCO_WEIGHTS:
        raise ValueError(
            f"no COCO weights for detector arch {arch!r}; COCO weights exist for "
            f"{sorted(COCO_WEIGHTS)} (train the light detector instead: weights=None)"
        )
    file_name = Path(COCO_WEIGHTS[arch].url).name
    return Path(torch.hub.get_dir()) / "checkpoints" / file_name


def resolve_weights_path(arch: str, weights) -> Path | None:
    """The file `weights` refers to ("coco", a path, or None), checked to exist."""
    if weights is None:
        return None
    if weights == "coco":
        path = coco_weights_path(arch)
        if not path.is_file():
            raise MissingWeightsError(
                f"COCO weights for {arch} not found: put the file {path.name} into the folder "
                f"{path.parent} (torch's checkpoint cache, $TORCH_HOME/hub/checkpoints; download "
                f"it elsewhere from {COCO_WEIGHTS[arch].url}). Nothing is downloaded at run time."
            )
        return path
    path = Path(weights)
    if not path.is_file():
        raise MissingWeightsError(
            f"detector checkpoint {path} not found: train one (the detector stage) or give "
            f"the path of an existing checkpoint"
        )
    return path


def build_detector(
    arch: str,
    num_classes: int,
    weights=None,
    min_size: int = 800,
    max_size: int = 1333,
    anchor_sizes: tuple[int, ...] | None = None,
    box_score_thresh: float = 0.05,
    box_detections_per_img: int = 100,
) -> MaskRCNN:
    """A torchvision Mask R-CNN, built offline and loaded with `weights`.

    `min_size`/`max_size` are the internal resize bounds: set them to the input size on small
    data (torchvision's default 800/1333 blows small images up). `box_score_thresh` is only the
    model's internal pre-filter; prediction applies its own score and mask thresholds and needs
    this one to be no higher. `anchor_sizes` (one size per FPN level) applies to the light arch.
    """
    if arch not in ARCHS:
        raise ValueError(f"unknown detector arch {arch!r}; use one of {list(ARCHS)}")
    weights_path = resolve_weights_path(arch, weights)
    pretrained = weights_path is not None
    common = {
        "num_classes": num_classes,
        "min_size": min_size,
        "max_size": max_size,
        "box_score_thresh": box_score_thresh,
        "box_detections_per_img": box_detections_per_img,
    }
    if arch == "resnet50_fpn":
        model = _resnet50_fpn_v1(pretrained, **common)
    elif arch == "resnet50_fpn_v2":
        model = _resnet50_fpn_v2(**common)
    else:
        model = _resnet18_fpn_light(anchor_sizes or LIGHT_ANCHOR_SIZES, **common)

    if weights_path is not None:
        state_dict = _read_state_dict(weights_path)
        try:
            model.load_state_dict(state_dict)
        except RuntimeError as error:
            raise ValueError(
                f"{weights_path}: weights do not fit a {arch} detector with {num_classes} classes "
                f"(wrong arch or num_classes for this file?): {error}"
            ) from error
        if weights == "coco":
            _match_coco_batchnorm(model, arch)
    return model


def _match_coco_batchnorm(model: MaskRCNN, arch: str) -> None:
    """torchvision's legacy v1 COCO weights were trained with a zero BN epsilon: a model
    holding them (from the cache file, or wrapped by the detector stage) must use it too."""
    if arch == "resnet50_fpn":
        _set_frozen_batchnorm_eps(model, 0.0)


def _resnet50_fpn_v1(pretrained: bool, **options) -> MaskRCNN:
    # As torchvision builds it: frozen BN and 3 trainable stages when starting from weights.
    norm_layer = FrozenBatchNorm2d if pretrained else nn.BatchNorm2d
    trainable_layers = 3 if pretrained else 5
    backbone = _resnet_fpn_extractor(resnet50(weights=None, norm_layer=norm_layer), trainable_layers)
    return MaskRCNN(backbone, **options)


def _resnet50_fpn_v2(**options) -> MaskRCNN:
    backbone = _resnet_fpn_extractor(resnet50(weights=None), 5, norm_layer=nn.BatchNorm2d)
    anchor_generator = _anchor_generator((32, 64, 128, 256, 512))
    rpn_head = RPNHead(backbone.out_channels, len(ANCHOR_ASPECT_RATIOS), conv_depth=2)
    box_head = FastRCNNConvFCHead(
        (backbone.out_channels, 7, 7), [256, 256, 256, 256], [1024], norm_layer=nn.BatchNorm2d
    )
    mask_head = MaskRCNNHeads(backbone.out_channels, [256, 256, 256, 256], 1, norm_layer=nn.BatchNorm2d)
    return MaskRCNN(
        backbone,
        rpn_anchor_generator=anchor_generator,
        rpn_head=rpn_head,
        box_head=box_head,
        mask_head=mask_head,
        **options,
    )


def _resnet18_fpn_light(anchor_sizes, num_classes: int, **options) -> MaskRCNN:
    if len(anchor_sizes) != 5:
        raise ValueError(f"anchor_sizes needs one size per FPN level (5), got {anchor_sizes}")
    # Trainable BatchNorm: this detector is trained from scratch, not fine-tuned.
    trunk = resnet18(weights=None, norm_layer=nn.BatchNorm2d)
    backbone = BackboneWithFPN(
        trunk,
        return_layers={"layer1": "0", "layer2": "1", "layer3": "2", "layer4": "3"},
        in_channels_list=[64, 128, 256, 512],
        out_channels=LIGHT_FPN_CHANNELS,
        extra_blocks=LastLevelMaxPool(),
    )
    feature_maps = ["0", "1", "2", "3"]
    mask_channels = LIGHT_MASK_HEAD_LAYERS[-1]
    return MaskRCNN(
        backbone,
        num_classes=None,  # given through the predictors below
        rpn_anchor_generator=_anchor_generator(anchor_sizes),
        rpn_head=RPNHead(LIGHT_FPN_CHANNELS, len(ANCHOR_ASPECT_RATIOS)),
        rpn_pre_nms_top_n_train=600,
        rpn_post_nms_top_n_train=300,
        rpn_pre_nms_top_n_test=300,
        rpn_post_nms_top_n_test=150,
        box_roi_pool=MultiScaleRoIAlign(feature_maps, output_size=7, sampling_ratio=2),
        box_head=TwoMLPHead(LIGHT_FPN_CHANNELS * 7 * 7, LIGHT_BOX_HEAD_DIM),
        box_predictor=FastRCNNPredictor(LIGHT_BOX_HEAD_DIM, num_classes),
        box_batch_size_per_image=128,
        mask_roi_pool=MultiScaleRoIAlign(feature_maps, output_size=14, sampling_ratio=2),
        mask_head=MaskRCNNHeads(LIGHT_FPN_CHANNELS, list(LIGHT_MASK_HEAD_LAYERS), 1),
        mask_predictor=MaskRCNNPredictor(mask_channels, mask_channels, num_classes),
        **options,
    )


def _anchor_generator(sizes) -> AnchorGenerator:
    return AnchorGenerator(
        sizes=tuple((int(size),) for size in sizes),
        aspect_ratios=(ANCHOR_ASPECT_RATIOS,) * len(sizes),
    )


def _set_frozen_batchnorm_eps(model: nn.Module, eps: float) -> None:
    for module in model.modules():
        if isinstance(module, FrozenBatchNorm2d):
            module.eps = eps


def _read_state_dict(path: Path) -> dict:
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(checkpoint, dict) and "state_dict" in checkpoint:
        return checkpoint["state_dict"]
    return checkpoint


# --- checkpoints of detectors trained here ---------------------------------------------------

def save_detector(path, model: MaskRCNN, build_options: dict, metadata: dict | None = None) -> Path:
    """Save weights with the `build_detector` arguments that rebuild the model (atomic write).

    `build_options` holds arch, num_classes, min_size, max_size and any other keyword of
    `build_detector` except weights. `metadata` (plain types, e.g. the training config) is kept
    alongside for the record.
    """
    if "arch" not in build_options or "num_classes" not in build_options:
        raise ValueError("build_options must name at least 'arch' and 'num_classes'")
    path = Path(path)
    checkpoint = {
        "format_version": CHECKPOINT_FORMAT_VERSION,
        "build_options": dict(build_options),
        "metadata": dict(metadata or {}),
        "state_dict": {key: value.detach().cpu() for key, value in model.state_dict().items()},
    }
    atomic_torch_save(checkpoint, path)
    return path


def read_detector_checkpoint(path) -> dict:
    """A `save_detector` file as its dict: format_version, build_options, metadata, state_dict.

    MissingWeightsError when the file is missing; ValueError when it is not one of ours."""
    path = Path(path)
    if not path.is_file():
        raise MissingWeightsError(
            f"detector checkpoint {path} not found: train it first (the detector stage)"
        )
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(checkpoint, dict) or "build_options" not in checkpoint:
        raise ValueError(
            f"{path}: not a checkpoint written by save_detector (no build options); "
            f"build it with build_detector(arch, num_classes, weights='{path}') instead"
        )
    return checkpoint


def detector_build_options(path) -> dict:
    """The `build_detector` arguments a `save_detector` file was saved with (arch, num_classes, ...)."""
    return dict(read_detector_checkpoint(path)["build_options"])


def load_detector(path, **overrides) -> MaskRCNN:
    """Rebuild a detector saved by `save_detector`; `overrides` replace saved build options
    (e.g. min_size/max_size for another image size, box_score_thresh)."""
    checkpoint = read_detector_checkpoint(path)
    options = {**checkpoint["build_options"], **overrides}
    model = build_detector(weights=path, **options)
    if checkpoint.get("metadata", {}).get("weights") == "coco":  # the detector stage's wrap
        _match_coco_batchnorm(model, options["arch"])
    return model


def weights_fingerprint(source) -> str:
    """sha256 of a weights file (path) or of a model's state_dict tensors (nn.Module).

    Recorded in the mask cache so masks from other weights are recognised as stale.
    """
    digest = hashlib.sha256()
    if isinstance(source, nn.Module):
        for name, tensor in sorted(source.state_dict().items()):
            tensor = tensor.detach().cpu().contiguous()
            digest.update(f"{name}:{tensor.dtype}:{tuple(tensor.shape)}".encode())
            digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
        return digest.hexdigest()
    path = Path(source)
    if not path.is_file():
        raise MissingWeightsError(f"cannot fingerprint {path}: file not found")
    return file_sha256(path)
