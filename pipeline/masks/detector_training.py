"""Train the light Mask R-CNN from scratch on the synthetic benchmark's instance annotations.

No pretrained weights exist offline, so the detector for the synthetic benchmark is trained
here, on its train ids only (the caller passes them). Seeded and single-process: equal inputs
and seed give equal weights on the same machine.
"""

from __future__ import annotations

import math
import random
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from tqdm import tqdm

from pipeline.masks.annotations import DetectionExample, boxes_from_masks, load_detection_example
from pipeline.masks.detector import LIGHT_ANCHOR_SIZES, build_detector, save_detector
from pipeline.masks.label_spaces import VEHICLE_NUM_CLASSES
from pipeline.masks.mask_cache_writer import image_to_tensor
from pipeline.runtime import (
    autocast,
    needs_grad_scaler,
    resolve_precision,
    use_deterministic_algorithms,
)


@dataclass
class DetectorTrainConfig:
    """How to train. min_size/max_size None = the training images' own size (no resize)."""

    arch: str = "resnet18_fpn_light"
    # 300 steps of 4 images at 128 x 416: about 3.5 min on 2 idle cores (0.7 s/step), 5.5 min
    # with torch.set_num_threads(1) (1.1 s/step); longer training raises mask IoU.
    steps: int = 300
    batch_size: int = 4
    # AdamW ("adam") trains this from-scratch detector much faster than SGD: on the synthetic
    # benchmark, 300 steps give held-out foreground IoU 0.85 (AdamW 1e-3) against 0.71 (SGD 0.02).
    optimizer: str = "adam"  # "sgd" or "adam" (AdamW)
    lr: float = 1e-3
    momentum: float = 0.9
    weight_decay: float = 1e-4
    warmup_steps: int = 50
    grad_clip_norm: float = 10.0
    hflip: bool = True  # flips the left image and its masks together; never used for stereo
    anchor_sizes: tuple[int, ...] = field(default_factory=lambda: tuple(LIGHT_ANCHOR_SIZES))
    # Instances with fewer visible pixels are dropped from the targets: a handful of pixels
    # is noise to learn from and barely counts in the pooled foreground IoU.
    min_instance_area: int = 20
    min_size: int | None = None
    max_size: int | None = None
    seed: int = 0


def flip_horizontally(example: DetectionExample) -> DetectionExample:
    masks = np.ascontiguousarray(example.masks[:, :, ::-1])
    return DetectionExample(
        image_id=example.image_id,
        image=np.ascontiguousarray(example.image[:, ::-1]),
        masks=masks,
        boxes=boxes_from_masks(masks),
        labels=example.labels,
    )


def drop_small_instances(example: DetectionExample, min_area: int) -> DetectionExample:
    keep = example.masks.reshape(len(example.masks), -1).sum(axis=1) >= min_area
    return DetectionExample(
        image_id=example.image_id,
        image=example.image,
        masks=example.masks[keep],
        boxes=example.boxes[keep],
        labels=example.labels[keep],
    )


def to_target(example: DetectionExample, device) -> dict:
    return {
        "boxes": torch.from_numpy(example.boxes).to(device),
        "labels": torch.from_numpy(example.labels).to(device),
        "masks": torch.from_numpy(example.masks.astype(np.uint8)).to(device),
    }


def build_options(config: DetectorTrainConfig, image_shape) -> dict:
    """The `build_detector` arguments of the trained model (saved with it)."""
    height, width = image_shape[:2]
    return {
        "arch": config.arch,
        "num_classes": VEHICLE_NUM_CLASSES,
        "min_size": config.min_size or min(height, width),
        "max_size": config.max_size or max(height, width),
        "anchor_sizes": list(config.anchor_sizes),
    }


def _learning_rate_factor(step: int, config: DetectorTrainConfig) -> float:
    # Linear warm-up (training from scratch diverges without it), then cosine decay to 0.
    if step < config.warmup_steps:
        return (step + 1) / config.warmup_steps
    progress = (step - config.warmup_steps) / max(1, config.steps - config.warmup_steps)
    return 0.5 * (1.0 + math.cos(math.pi * progress))


def _batches(num_examples: int, batch_size: int, rng: random.Random):
    """Endless shuffled batches of example indices, reshuffled every epoch."""
    while True:
        order = list(range(num_examples))
        rng.shuffle(order)
        for start in range(0, num_examples - batch_size + 1, batch_size):
            yield order[start:start + batch_size]


def train_detector(
    root,
    ids,
    config: DetectorTrainConfig | None = None,
    device="cpu",
    out_path=None,
    progress: bool = True,
    precision: str = "fp32",
):
    """Train a detector on the images `ids` under the synthetic benchmark `root`, the forward
    pass at `precision` (pipeline.runtime: fp32, or bf16 / fp16 autocast).

    Returns the model (eval mode). With `out_path`, also saves it with `save_detector`, so
    `load_detector(out_path)` rebuilds it.
    """
    config = config or DetectorTrainConfig()
    ids = list(ids)
    if not ids:
        raise ValueError(f"no training ids given for the detector (root {root})")
    if config.optimizer not in ("sgd", "adam"):
        raise ValueError(f"optimizer must be 'sgd' or 'adam', got {config.optimizer!r}")
    device = torch.device(device)
    precision = resolve_precision(precision, device)
    torch.manual_seed(config.seed)
    use_deterministic_algorithms()
    rng = random.Random(config.seed)

    examples = [
        drop_small_instances(load_detection_example(root, image_id), config.min_instance_area)
        for image_id in tqdm(ids, desc="detector data", unit="img", disable=not progress)
    ]
    options = build_options(config, examples[0].image.shape)
    model = build_detector(weights=None, **options).to(device)
    model.train()

    parameters = [parameter for parameter in model.parameters() if parameter.requires_grad]
    if config.optimizer == "sgd":
        optimizer = torch.optim.SGD(
            parameters, lr=config.lr, momentum=config.momentum, weight_decay=config.weight_decay
        )
    else:
        optimizer = torch.optim.AdamW(parameters, lr=config.lr, weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: _learning_rate_factor(step, config)
    )

    scaler = torch.amp.GradScaler(device.type, enabled=needs_grad_scaler(precision))
    batch_size = min(config.batch_size, len(examples))
    batches = _batches(len(examples), batch_size, rng)
    bar = tqdm(range(config.steps), desc="detector training", unit="step", disable=not progress)
    for _ in bar:
        batch = [examples[index] for index in next(batches)]
        if config.hflip:
            batch = [flip_horizontally(item) if rng.random() < 0.5 else item for item in batch]
        images = [image_to_tensor(item.image, device) for item in batch]
        targets = [to_target(item, device) for item in batch]
        with autocast(precision, device):
            losses = model(images, targets)
        loss = sum(value.float() for value in losses.values())
        if not torch.isfinite(loss):
            raise FloatingPointError(
                f"detector loss became {loss.item()} ({ {k: v.item() for k, v in losses.items()} }): "
                f"lower the learning rate (now {config.lr}) or lengthen the warm-up"
            )
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.unscale_(optimizer)  # clip the true gradients, not the scaled ones
        torch.nn.utils.clip_grad_norm_(parameters, config.grad_clip_norm)
        scaler.step(optimizer)
        scaler.update()
        scheduler.step()
        bar.set_postfix(loss=f"{loss.item():.3f}", mask=f"{losses['loss_mask'].item():.3f}")

    model.eval()
    if out_path is not None:
        save_detector(out_path, model, options, metadata={"train_config": asdict(config), "ids": ids,
                                                          "precision": precision})
    return model
