"""The batches of a training run: each process's share of the batch, the DataLoader with its
seeded shuffle, and what makes an epoch's crops and order functions of (seed, epoch) alone, so a
resumed run repeats them (pipeline.engine.trainer's `train` runs on these).
"""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import DataLoader, RandomSampler
from torch.utils.data.distributed import DistributedSampler

from pipeline.engine import distributed
from pipeline.engine.training_config import TrainConfig
from pipeline.models.feature_extraction import smallest_pooled_map


def process_batch_size(train_config: TrainConfig, world_size: int) -> int:
    """Each of `world_size` processes' share of the batch. ValueError, before any work, when
    the batch does not split evenly, or when one image per process meets a crop that PSMNet's
    SPP pools to 1x1 (both sides under 512 px): BatchNorm refuses that in the first step."""
    batch_size = distributed.per_process_batch_size(train_config.batch_size, world_size)
    height, width = train_config.crop
    if batch_size * smallest_pooled_map(height, width) < 2:
        per = "" if world_size == 1 else f" over {world_size} processes"
        raise ValueError(
            f"batch_size {train_config.batch_size}{per} gives one image per process, and the "
            f"{height}x{width} crop pools PSMNet's coarsest SPP branch to 1x1: BatchNorm needs "
            "more than one value per channel in training. Use a batch of 2 or more per process, "
            "or a crop with a side of 512 px or more")
    return batch_size


def epoch_seed(seed: int, epoch: int) -> int:
    """The shuffling seed of one epoch: a function of (seed, epoch) only, so resume repeats it."""
    return int(np.random.SeedSequence([seed, epoch]).generate_state(1)[0])


def seed_epoch(dataset, sampler, generator: torch.Generator, seed: int, epoch: int) -> None:
    """Make the epoch's crops and order functions of (seed, epoch), so a resumed run repeats them."""
    if hasattr(dataset, "set_epoch"):
        dataset.set_epoch(epoch)
    if isinstance(sampler, DistributedSampler):
        sampler.set_epoch(epoch)
    else:
        generator.manual_seed(epoch_seed(seed, epoch))


def make_loader(dataset, train_config: TrainConfig, context, device):
    """DataLoader with a per-epoch seeded shuffle (RandomSampler or DistributedSampler)."""
    batch_size = process_batch_size(train_config, context.world_size)
    generator = torch.Generator()
    if context.enabled:
        sampler = DistributedSampler(dataset, num_replicas=context.world_size, rank=context.rank,
                                     shuffle=True, seed=train_config.seed, drop_last=True)
    else:
        sampler = RandomSampler(dataset, generator=generator)
    loader = DataLoader(
        dataset, batch_size=batch_size, sampler=sampler, num_workers=train_config.workers,
        drop_last=True, pin_memory=device.type == "cuda", generator=generator,
    )
    if len(loader) == 0:
        raise ValueError(
            f"the training set has {len(dataset)} samples, fewer than one batch of {batch_size} "
            f"per process: lower batch_size (now {train_config.batch_size}) or add data"
        )
    return loader, sampler, generator


def steps_in_epoch(loader, train_config: TrainConfig) -> int:
    """The optimizer steps of one epoch: the loader's batches, at most steps_per_epoch."""
    if train_config.steps_per_epoch is None:
        return len(loader)
    return min(len(loader), train_config.steps_per_epoch)


def check_dataset(dataset, train_config: TrainConfig) -> None:
    """ValueError when the dataset crops another size than the config records."""
    crop = getattr(dataset, "crop_size", None)
    if crop is not None and tuple(crop) != tuple(train_config.crop):
        raise ValueError(
            f"the dataset crops {tuple(crop)} but the train config says crop "
            f"{tuple(train_config.crop)}: build StereoTrainingDataset with crop_size=config.crop"
        )


def to_device(batch: dict, device: torch.device) -> dict:
    """A batch's tensors on `device` (the image ids stay as they are)."""
    non_blocking = device.type == "cuda"
    return {key: value.to(device, non_blocking=non_blocking) if torch.is_tensor(value) else value
            for key, value in batch.items()}
