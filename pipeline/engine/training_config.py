"""Configs of a training run: the model to build and the optimisation recipe."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from pipeline.engine.mask_sources import MASK_SOURCES
from pipeline.models.psmnet import STACKHOURGLASS_SIZE_MULTIPLE, check_settings
from pipeline.runtime import check_runtime_settings


@dataclass(frozen=True)
class ModelConfig:
    """The PSMNet to build (pipeline.models.PSMNet's arguments); saved inside model.pt."""

    maxdisp: int = 192
    width: int = 32
    num_hourglasses: int = 3
    variant: str = "stackhourglass"
    align_corners: bool = False
    negate_cost: bool = False

    def __post_init__(self):
        # refused here, before any work, not later from inside the network
        check_settings(self.maxdisp, self.width, self.num_hourglasses, self.variant)


def build_model(config: ModelConfig) -> torch.nn.Module:
    """A freshly initialised PSMNet (on the CPU) for `config`."""
    from pipeline.models import PSMNet  # here, so that importing configs stays light

    return PSMNet(
        maxdisp=config.maxdisp,
        width=config.width,
        num_hourglasses=config.num_hourglasses,
        variant=config.variant,
        align_corners=config.align_corners,
        negate_cost=config.negate_cost,
    )


@dataclass(frozen=True)
class TrainConfig:
    """The optimisation recipe of one training phase (pretrain or finetune).

    epochs: passes over the dataset (0: no training, the model keeps its init weights). lr: Adam's learning rate, multiplied by gamma at each
    epoch in milestones (PSMNet's KITTI finetune: 1e-3, then 1e-4 after epoch 200).
    batch_size: the GLOBAL batch; with DDP each of the N processes takes batch_size / N.
    crop: (h, w) of the random training crop; the caller builds the dataset with it, the
    trainer records it in the checkpoint fingerprint. steps_per_epoch: an optional cap of
    optimizer steps per epoch (None: the whole dataset). workers: DataLoader processes.
    device: "auto" (CUDA when available), "cpu" or "cuda". precision: "fp32", "bf16" or "fp16"
    (autocast; fp16 on CUDA only, with a GradScaler; pipeline.runtime). activation_checkpointing:
    recompute the feature extraction's and the 3D aggregation's activations in backward (less
    memory, more time, the same gradients; pipeline.models.activation_checkpointing).
    log_every: logging (the caller's logger and the progress bar) every this many steps.
    masks: where the fg/bg split's vehicle masks come from (pipeline.engine.mask_sources:
    MASK_SOURCES); the caller builds the dataset with them, the trainer records
    it in the checkpoint fingerprint.
    """

    epochs: int = 10
    lr: float = 1e-3
    milestones: tuple[int, ...] = ()
    gamma: float = 0.1
    batch_size: int = 12
    crop: tuple[int, int] = (256, 512)
    seed: int = 0
    workers: int = 0
    device: str = "auto"
    precision: str = "fp32"
    activation_checkpointing: bool = False
    steps_per_epoch: int | None = None
    log_every: int = 10
    masks: str = "detector"

    def __post_init__(self):
        # frozen dataclass: normalise lists (as a settings file gives them) to tuples
        object.__setattr__(self, "milestones", tuple(int(m) for m in self.milestones))
        object.__setattr__(self, "crop", tuple(int(c) for c in self.crop))
        if self.epochs < 0:
            raise ValueError(f"epochs must be >= 0 (0: keep the init weights), got {self.epochs}")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"lr must be a finite number > 0, got {self.lr}")
        if any(milestone < 1 for milestone in self.milestones):
            raise ValueError(f"milestones must be epochs >= 1, got {list(self.milestones)}")
        if not (math.isfinite(self.gamma) and self.gamma > 0):
            raise ValueError(f"gamma must be a finite number > 0, got {self.gamma}")
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")
        if len(self.crop) != 2 or min(self.crop) < 1 or any(c % STACKHOURGLASS_SIZE_MULTIPLE for c in self.crop):
            raise ValueError(f"crop must be [height, width], each a positive multiple of "
                             f"{STACKHOURGLASS_SIZE_MULTIPLE} (the network's coarsest stride), got {list(self.crop)}")
        check_runtime_settings(self.device, self.precision)
        if self.steps_per_epoch is not None and self.steps_per_epoch < 1:
            raise ValueError(f"steps_per_epoch must be >= 1 or null, got {self.steps_per_epoch}")
        if self.log_every < 1:
            raise ValueError(f"log_every must be >= 1, got {self.log_every}")
        if self.masks not in MASK_SOURCES:
            raise ValueError(f"masks '{self.masks}' is unknown; use one of {MASK_SOURCES}")
        if self.workers < 0:
            raise ValueError(f"workers must be >= 0, got {self.workers}")
