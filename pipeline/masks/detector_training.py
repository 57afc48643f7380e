"""Train the light Mask R-CNN from scratch on the synthetic benchmark's instance annotations.

No pretrained weights exist offline, so the detector for the synthetic benchmark is trained
here, on its train ids only (the caller passes them). Seeded and single-process: equal inputs
and seed give equal weights on the same machine.

With a `checkpoint_path`, training saves its whole state there every CHECKPOINT_EVERY steps
(the weights, AdamW's and the schedule's state, the batch order and the RNGs), so a run
killed midway and started again resumes from the last one and ends with bitwise the weights
of a run never stopped; a finished run deletes it. A checkpoint of other settings, training
images or code is started over, saying which changed (as the masks stage's partial cache is).
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import random
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from pipeline.checkpoint_files import atomic_torch_save, differing_settings, set_python_random_state
from pipeline.fingerprint import PACKAGE, source_fingerprint
from pipeline.masks.annotations import DetectionExample, boxes_from_masks, load_detection_example
from pipeline.masks.detector import LIGHT_ANCHOR_SIZES, build_detector, save_detector
from pipeline.masks.label_spaces import VEHICLE_NUM_CLASSES
from pipeline.masks.mask_cache_writer import image_to_tensor
from pipeline.precision_check import checked_precision, kernel_cases
from pipeline.runtime import (
    autocast,
    needs_grad_scaler,
    resolve_precision,
    use_deterministic_algorithms,
)

# Steps between checkpoints: at most about a minute of work lost on a 2-core CPU (1.1-1.4 s per
# step of the default recipe), for a save of about 150 MB (weights and AdamW's two moments).
CHECKPOINT_EVERY = 50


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


class ShuffledBatches:
    """Endless shuffled batches of example indices, reshuffled by `rng` whenever a full batch
    no longer fits in the epoch's order; its state (the order, the position) goes into a
    checkpoint so that a resumed run draws the same batches."""

    def __init__(self, num_examples: int, batch_size: int, rng: random.Random):
        self.num_examples, self.batch_size, self.rng = num_examples, batch_size, rng
        self.order: list[int] = []
        self.position = 0

    def next(self) -> list[int]:
        if self.position + self.batch_size > len(self.order):
            self.order = list(range(self.num_examples))
            self.rng.shuffle(self.order)
            self.position = 0
        batch = self.order[self.position:self.position + self.batch_size]
        self.position += self.batch_size
        return batch

    def state(self) -> dict:
        return {"order": list(self.order), "position": self.position, "rng": self.rng.getstate()}

    def restore(self, state: dict) -> None:
        self.order, self.position = list(state["order"]), int(state["position"])
        set_python_random_state(self.rng, state["rng"])


def examples_fingerprint(examples: list[DetectionExample]) -> str:
    """sha256 of the training examples as the detector sees them: ids, pixels, masks, labels."""
    digest = hashlib.sha256()
    for example in examples:
        digest.update(example.image_id.encode())
        for array in (example.image, example.masks, example.labels):
            digest.update(str(array.shape).encode())
            digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


def training_settings(config: DetectorTrainConfig, examples, precision: str, device) -> dict:
    """What determines the trained weights, as a checkpoint records them."""
    settings = {f"detector.{key}": value for key, value in
                json.loads(json.dumps(asdict(config))).items()}
    settings.update({"runtime.precision": precision, "runtime.device": torch.device(device).type,
                     "input.examples": examples_fingerprint(examples),
                     "input.code": source_fingerprint(PACKAGE)})
    return settings


def _save_checkpoint(path: Path, step: int, settings: dict, model, optimizer, scheduler, scaler,
                     batches: ShuffledBatches) -> None:
    state = {"settings": settings, "step": step, "model": model.state_dict(),
             "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
             "scaler": scaler.state_dict(), "torch_rng": torch.get_rng_state(),
             "batches": batches.state()}
    device = next(model.parameters()).device
    if device.type == "cuda":
        state["cuda_rng"] = torch.cuda.get_rng_state(device)
    atomic_torch_save(state, path)


def _resume(checkpoint: dict, model, optimizer, scheduler, scaler, batches: ShuffledBatches,
            device: torch.device) -> int:
    """Put a checkpoint's state into the freshly built training objects; its step."""
    model.load_state_dict(checkpoint["model"])
    optimizer.load_state_dict(checkpoint["optimizer"])
    scheduler.load_state_dict(checkpoint["scheduler"])
    if checkpoint["scaler"]:  # empty when saved with the scaler off (no fp16)
        scaler.load_state_dict(checkpoint["scaler"])
    torch.set_rng_state(checkpoint["torch_rng"])
    if "cuda_rng" in checkpoint:  # the proposal samplers draw on the device's generator
        torch.cuda.set_rng_state(checkpoint["cuda_rng"], device)
    batches.restore(checkpoint["batches"])
    return int(checkpoint["step"])


def _read_checkpoint(path: Path, settings: dict) -> dict | None:
    """The checkpoint at `path` when it was written with `settings`; None (and a line saying
    why) when there is none, it cannot be read, or its settings differ."""
    if not path.is_file():
        return None
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
        stored = checkpoint["settings"]
    except Exception as error:  # noqa: BLE001 (truncated or foreign: train afresh)
        print(f"{path}: not a detector training checkpoint ({type(error).__name__}); "
              "training from the start")
        return None
    changed = differing_settings(stored, settings)
    if changed:
        print(f"{path} was written with other settings or inputs ({', '.join(changed)}); "
              "training from the start")
        return None
    return checkpoint


def _kernel_cases(model, batch: list[DetectionExample], device) -> list:
    """The convolution and linear calls (pipeline.precision_check) of one training forward of
    `model` on `batch`, run on a copy (its BatchNorm statistics stay as they are)."""
    trial = copy.deepcopy(model)
    images = [image_to_tensor(item.image, device) for item in batch]
    targets = [to_target(item, device) for item in batch]
    return kernel_cases(lambda: trial(images, targets))


def train_detector(
    root,
    ids,
    config: DetectorTrainConfig | None = None,
    device="cpu",
    out_path=None,
    progress: bool = True,
    precision: str = "fp32",
    checkpoint_path=None,
    checkpoint_every: int = CHECKPOINT_EVERY,
):
    """Train a detector on the images `ids` under the synthetic benchmark `root`, the forward
    pass at `precision` (pipeline.runtime: fp32, or bf16 / fp16 autocast).

    Returns the model (eval mode). With `out_path`, also saves it with `save_detector`, so
    `load_detector(out_path)` rebuilds it. With `checkpoint_path`, resumes from the checkpoint
    there when it was written with the same settings and inputs, saves one every
    `checkpoint_every` steps, and deletes it at the end (see the module's doc).
    """
    config = config or DetectorTrainConfig()
    ids = list(ids)
    if not ids:
        raise ValueError(f"no training ids given for the detector (root {root})")
    if config.optimizer not in ("sgd", "adam"):
        raise ValueError(f"optimizer must be 'sgd' or 'adam', got {config.optimizer!r}")
    device = torch.device(device)
    setting, precision = precision, resolve_precision(precision, device)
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
    # bf16 on the CPU only where this CPU's kernels get the detector's layers right
    batch_size = min(config.batch_size, len(examples))
    precision = checked_precision(
        setting, precision, device, what="detector training",
        cases=lambda: _kernel_cases(model, examples[:batch_size], device))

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
    batches = ShuffledBatches(len(examples), batch_size, rng)

    first_step = 0
    if checkpoint_path is not None:
        checkpoint_path = Path(checkpoint_path)
        settings = training_settings(config, examples, precision, device)
        checkpoint = _read_checkpoint(checkpoint_path, settings)
        if checkpoint is not None:
            first_step = _resume(checkpoint, model, optimizer, scheduler, scaler, batches, device)
            print(f"resuming detector training from {checkpoint_path} at step {first_step}")

    bar = tqdm(range(first_step, config.steps), desc="detector training", unit="step",
               initial=first_step, total=config.steps, disable=not progress)
    for step in bar:
        batch = [examples[index] for index in batches.next()]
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
        done = step + 1
        if checkpoint_path is not None and done % checkpoint_every == 0 and done < config.steps:
            _save_checkpoint(checkpoint_path, done, settings, model, optimizer, scheduler, scaler,
                             batches)

    model.eval()
    if out_path is not None:
        save_detector(out_path, model, options, metadata={"train_config": asdict(config), "ids": ids,
                                                          "precision": precision})
    if checkpoint_path is not None:
        checkpoint_path.unlink(missing_ok=True)
    return model
