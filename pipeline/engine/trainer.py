"""The training loop: Adam + MultiStepLR, a checkpoint every epoch, exact resume, optional DDP.

    train(model_config, train_config, loss_config, dataset, work_dir) -> TrainingResult

One run, step by step: `restore_training_state` (a fresh seeded model, the init weights, or
the checkpoint of an interrupted run), then per epoch `seed_epoch`, `train_one_epoch` and
`save_checkpoint`, then `finish_training` (equal DDP replicas, model.pt). The batches (each
process's share, the seeded loader, `seed_epoch`) are pipeline.engine.training_loader's.

Files in work_dir:
- checkpoint.pt after every epoch (see pipeline.engine.training_checkpoint), written atomically. A run
  started again with a checkpoint.pt in its work dir resumes after the last finished epoch; on
  the CPU with the same settings it ends with bitwise the same weights as a run never stopped
  (every random draw comes from the seed and the epoch: the shuffling generator is re-seeded
  each epoch and the dataset derives its crops from (seed, epoch, index); the RNG states are
  restored too, for anything else that draws). On CUDA the run is seeded the same way but some
  kernels (atomic adds in backward) are not bitwise deterministic.
- model.pt at the end: {"state_dict", "model_config"}.
The run's summary (final losses, steps, seconds, world size) is returned, not written.

Progress goes to the caller's TrainingLogger, if any (the main process alone calls it).

A NaN or infinite loss stops the run with TrainingDivergedError before the step is taken; the
last checkpoint (that of the last finished epoch) is left as it was.

Multi-GPU: launch the calling script with torchrun; with WORLD_SIZE > 1 the loop runs under
DDP (pipeline.engine.distributed) and rank 0 alone logs and writes files.
"""

from __future__ import annotations

import dataclasses
import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
from tqdm import tqdm

from pipeline.checkpoint_files import atomic_torch_save
from pipeline.engine import distributed
from pipeline.engine.training_checkpoint import (
    CHECKPOINT_NAME,
    MODEL_NAME,
    CheckpointMismatchError,
    check_settings,
    load_training_checkpoint,
    restore_rng_states,
    rng_states,
    run_settings,
    save_model,
)
from pipeline.engine.training_config import ModelConfig, TrainConfig, build_model
from pipeline.engine.training_loader import (
    check_dataset,
    make_loader,
    process_batch_size,
    seed_epoch,
    steps_in_epoch,
    to_device,
)
from pipeline.errors import UserError
from pipeline.losses import LOSS_PARAMS_RENAMES, LossConfig, stereo_loss
from pipeline.models import load_psmnet_checkpoint
from pipeline.precision_check import checked_precision, kernel_cases
from pipeline.runtime import (
    autocast,
    barrier,
    init_distributed,
    needs_grad_scaler,
    resolve_device,
    resolve_precision,
    teardown,
    use_deterministic_algorithms,
)

ADAM_BETAS = (0.9, 0.999)  # PSMNet's and the paper's


class TrainingDivergedError(UserError, RuntimeError):
    """The loss became NaN or infinite."""


class TrainingLogger(Protocol):
    """Where a run reports its progress. Loss parts are {"total": ..., <part>: ...}, the mean
    over processes; the main process alone calls the logger."""

    def start(self, resume_step: int) -> None:
        """Before the first step; resume_step: the steps an earlier run took (0: a fresh run)."""

    def log_step(self, step: int, parts: dict[str, float], lr: float) -> None:
        """Every train_config.log_every steps: that step's loss parts."""

    def log_epoch(self, epoch: int, step: int, parts: dict[str, float], lr: float) -> None:
        """After each epoch: epochs finished, steps taken, the epoch's mean loss parts."""

    def close(self, ok: bool) -> None:
        """Once, after start: ok is True when model.pt is written, False on an error."""


@dataclass(frozen=True)
class TrainingResult:
    """What a finished run returns: its final weights and its summary."""

    model_path: Path
    epochs: int
    steps: int
    steps_per_epoch: int
    seconds: float
    final_loss: float | None
    final_parts: dict[str, float]
    resumed_from_epoch: int | None  # None: a fresh run
    world_size: int
    replica_max_abs_diff: float
    device: str
    precision: str  # the one training ran at (runtime.precision auto resolved)

    def summary(self) -> dict:
        """Every field but model_path, in order: plain values, ready for JSON."""
        return {item.name: getattr(self, item.name) for item in dataclasses.fields(self)
                if item.name != "model_path"}


@dataclass
class TrainingState:
    """What a checkpoint holds of a run: the model and its optimisation state, the counters."""

    model: torch.nn.Module  # DDP-wrapped once training starts under torchrun
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.MultiStepLR
    scaler: torch.amp.GradScaler
    epoch: int = 0  # epochs finished
    step: int = 0  # optimizer steps taken
    seconds_before: float = 0.0  # training time of the runs this one resumes
    epoch_parts: dict[str, float] = field(default_factory=dict)  # of the last finished epoch


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)  # seeds every CUDA device too


def _mean_parts(parts: dict, context, device) -> dict:
    """The loss parts averaged over processes, so every rank sees (and decides on) the same."""
    if not context.enabled:
        return parts
    names = list(parts)
    values = torch.tensor([parts[name] for name in names], dtype=torch.float64, device=device)
    return dict(zip(names, distributed.mean_over_processes(values, context).tolist()))


def train(model_config: ModelConfig, train_config: TrainConfig, loss_config: LossConfig,
          dataset, work_dir, init_weights=None, logger: TrainingLogger | None = None,
          inputs=None, on_mismatch=None) -> TrainingResult:
    """Train (or resume training) a PSMNet; return model.pt's path and the run's summary.

    dataset: a torch Dataset of "Training batches" dicts (StereoTrainingDataset), with
    set_epoch(epoch) for per-epoch crops. init_weights: a model.pt or PSMNet checkpoint to start
    from (pretrain -> finetune); ignored when resuming. logger: where progress goes (None: the
    progress bar only). inputs: content fingerprints of the data behind `dataset` (see
    pipeline.fingerprint), part of the checkpoint's fingerprint, so that a checkpoint of other
    data is refused like one of other settings: with CheckpointMismatchError, or, when
    `on_mismatch` is given, by calling it with that error and training afresh (the first
    finished epoch then replaces the old checkpoint, so a run that fails before it, on an
    unreadable input say, leaves it as it was). Raises TrainingDivergedError for a NaN/inf
    loss.
    """
    device = resolve_device(train_config.device)  # under torchrun: this process's GPU
    precision = resolve_precision(train_config.precision, device)
    context = init_distributed(device)
    try:
        # bf16 on the CPU only where this CPU's kernels get this run's layers right; the
        # checkpoint records the precision that ran
        batch_size = process_batch_size(train_config, context.world_size)
        precision = checked_precision(
            train_config.precision, precision, device, what="training",
            cases=lambda: _kernel_cases(model_config, batch_size, train_config.crop))
        train_config = dataclasses.replace(train_config, precision=precision)
        return _train(model_config, train_config, loss_config, dataset, Path(work_dir),
                      init_weights, logger, inputs, device, context, on_mismatch)
    finally:
        teardown(context)


def _kernel_cases(model_config: ModelConfig, batch_size: int, crop) -> list:
    """The convolution calls (pipeline.precision_check) of a training step of this model,
    batch and crop; the global RNG is left as it was, so the run's weights and draws do not
    change."""
    with torch.random.fork_rng(devices=[]):
        model = build_model(model_config).train()
        left, right = torch.rand(2, batch_size, 3, *crop)
        return kernel_cases(lambda: model(left, right))


def _train(model_config, train_config, loss_config, dataset, work_dir, init_weights, logger,
           inputs, device, context, on_mismatch) -> TrainingResult:
    check_dataset(dataset, train_config)
    checkpoint_path = work_dir / CHECKPOINT_NAME
    settings = run_settings(model_config, train_config, loss_config, len(dataset), init_weights,
                            inputs, loss_renames=LOSS_PARAMS_RENAMES)
    try:
        state = restore_training_state(model_config, train_config, checkpoint_path, settings,
                                       init_weights, device)
    except CheckpointMismatchError as mismatch:
        if on_mismatch is None:
            raise
        on_mismatch(mismatch)  # in the same process group: a new one could hang under torchrun
        state = restore_training_state(model_config, train_config, checkpoint_path, settings,
                                       init_weights, device, resume=False)
    start_epoch = state.epoch
    state.model = distributed.wrap_model(state.model, context, device)
    loader, sampler, generator = make_loader(dataset, train_config, context, device)
    steps_per_epoch = steps_in_epoch(loader, train_config)

    logger = logger if context.is_main else None
    if logger is not None:
        logger.start(resume_step=state.step)
    started = time.perf_counter()
    try:
        with tqdm(total=(train_config.epochs - start_epoch) * steps_per_epoch, desc="train",
                  unit="step", disable=not context.is_main, dynamic_ncols=True) as progress:
            for epoch in range(start_epoch, train_config.epochs):
                seed_epoch(dataset, sampler, generator, train_config.seed, epoch)
                lr = state.optimizer.param_groups[0]["lr"]  # MultiStepLR: fixed within an epoch
                state.epoch_parts = train_one_epoch(
                    state, loader, epoch, loss_config, train_config, device, context,
                    progress=progress, logger=logger, checkpoint_path=checkpoint_path)
                state.scheduler.step()
                state.epoch = epoch + 1
                if logger is not None:
                    logger.log_epoch(state.epoch, state.step, state.epoch_parts, lr)
                if context.is_main:
                    save_checkpoint(state, checkpoint_path, settings,
                                    seconds=state.seconds_before + time.perf_counter() - started)
        model_path = work_dir / MODEL_NAME
        replica_difference = finish_training(state.model, model_config, model_path, context)
    except BaseException:
        if logger is not None:
            logger.close(ok=False)
        raise

    result = TrainingResult(
        model_path=model_path,
        epochs=train_config.epochs,
        steps=state.step,
        steps_per_epoch=steps_per_epoch,
        seconds=round(state.seconds_before + time.perf_counter() - started, 3),
        final_loss=state.epoch_parts.get("total"),
        final_parts=state.epoch_parts,
        resumed_from_epoch=start_epoch if start_epoch > 0 else None,
        world_size=context.world_size,
        replica_max_abs_diff=replica_difference,
        device=str(device),
        precision=train_config.precision,
    )
    if logger is not None:
        logger.close(ok=True)
    barrier(context)  # other ranks return once model.pt exists
    return result


def restore_training_state(model_config: ModelConfig, train_config: TrainConfig,
                           checkpoint_path: Path, settings: dict, init_weights,
                           device, resume: bool = True) -> TrainingState:
    """The seeded model with its optimizer, scheduler and AMP scaler, on `device`; the weights,
    their optimisation state, counters and RNG states from checkpoint_path when it exists and
    `resume` (refused, CheckpointMismatchError, when written with other settings), else the
    weights of init_weights (when given)."""
    seed_everything(train_config.seed)
    use_deterministic_algorithms()
    model = build_model(model_config)
    model.activation_checkpointing = train_config.activation_checkpointing
    checkpoint = None
    if resume and checkpoint_path.is_file():
        checkpoint = load_training_checkpoint(checkpoint_path)
        check_settings(checkpoint_path, checkpoint["settings"], settings)
        model.load_state_dict(checkpoint["model"])
    elif init_weights is not None:
        load_psmnet_checkpoint(init_weights, model, strict=True)
    model.to(device)

    optimizer = torch.optim.Adam(model.parameters(), lr=train_config.lr, betas=ADAM_BETAS)
    scheduler = torch.optim.lr_scheduler.MultiStepLR(
        optimizer, milestones=list(train_config.milestones), gamma=train_config.gamma
    )
    scaler = torch.amp.GradScaler(device.type,
                                  enabled=needs_grad_scaler(train_config.precision))
    state = TrainingState(model, optimizer, scheduler, scaler)
    if checkpoint is not None:
        optimizer.load_state_dict(checkpoint["optimizer"])
        scheduler.load_state_dict(checkpoint["scheduler"])
        if checkpoint["scaler"]:  # empty when saved with AMP off
            scaler.load_state_dict(checkpoint["scaler"])
        restore_rng_states(checkpoint["rng"])
        state.epoch, state.step = checkpoint["epoch"], checkpoint["step"]
        state.seconds_before, state.epoch_parts = checkpoint["seconds"], checkpoint["epoch_parts"]
    return state


def train_one_epoch(state: TrainingState, loader, epoch: int, loss_config: LossConfig,
                    train_config: TrainConfig, device, context, progress, logger,
                    checkpoint_path: Path) -> dict[str, float]:
    """One epoch's optimizer steps (at most train_config.steps_per_epoch); return its mean loss
    parts. Raises TrainingDivergedError, before the step, at a non-finite loss."""
    steps_per_epoch = steps_in_epoch(loader, train_config)
    state.model.train()
    lr = state.optimizer.param_groups[0]["lr"]
    sums = {}
    for step_in_epoch, batch in enumerate(loader):
        if step_in_epoch >= steps_per_epoch:
            break
        batch = to_device(batch, device)
        with autocast(train_config.precision, device):
            outputs = state.model(batch["left"], batch["right"])
            total, parts = stereo_loss(outputs, batch, loss_config)
        parts = _mean_parts(parts, context, device)
        if not all(np.isfinite(list(parts.values()))):  # before the step: weights stay good
            raise TrainingDivergedError(_divergence_message(
                parts, epoch, step_in_epoch, state.step, train_config, checkpoint_path))

        state.optimizer.zero_grad(set_to_none=True)
        state.scaler.scale(total).backward()
        state.scaler.step(state.optimizer)
        state.scaler.update()
        state.step += 1
        for name, value in parts.items():
            sums[name] = sums.get(name, 0.0) + value

        if state.step % train_config.log_every == 0:
            progress.set_postfix(epoch=epoch + 1, loss=f"{parts['total']:.4f}")
            if logger is not None:
                logger.log_step(state.step, parts, lr)
        progress.update(1)
    return {name: value / steps_per_epoch for name, value in sums.items()}


def save_checkpoint(state: TrainingState, path: Path, settings: dict, seconds: float) -> None:
    """checkpoint.pt of the epochs finished so far (atomic: a kill leaves the previous one)."""
    atomic_torch_save({
        "model": distributed.unwrap_model(state.model).state_dict(),
        "optimizer": state.optimizer.state_dict(),
        "scheduler": state.scheduler.state_dict(),
        "scaler": state.scaler.state_dict(),
        "rng": rng_states(),
        "epoch": state.epoch,  # epochs finished
        "step": state.step,
        "seconds": seconds,
        "epoch_parts": state.epoch_parts,
        "settings": settings,
    }, path)


def finish_training(model: torch.nn.Module, model_config: ModelConfig, model_path: Path,
                    context) -> float:
    """Make DDP replicas equal, check them, save model.pt (main process); return the replicas'
    largest weight difference (0.0)."""
    # DDP: BatchNorm statistics differ after each rank's last forward; make replicas equal
    distributed.broadcast_buffers(model, context)
    replica_difference = distributed.max_replica_difference(model, context)
    if replica_difference != 0.0:
        raise RuntimeError(f"DDP replicas ended with different weights (max |diff| "
                           f"{replica_difference}): a rank trained on other settings or data")
    if context.is_main:
        save_model(model_path, distributed.unwrap_model(model).state_dict(), model_config)
    return replica_difference


def _divergence_message(parts, epoch, step_in_epoch, global_step, train_config,
                        checkpoint_path) -> str:
    shown = ", ".join(f"{name}={value:.6g}" for name, value in parts.items())
    if checkpoint_path.is_file():
        kept = f"The last good checkpoint {checkpoint_path} is left as it was"
    else:
        kept = "No checkpoint had been written yet"
    return (
        f"training diverged: non-finite loss at epoch {epoch + 1} of {train_config.epochs}, "
        f"step {step_in_epoch + 1} of that epoch (global step {global_step + 1}); loss parts: "
        f"{shown}. {kept}. Lower the learning rate (now {train_config.lr}) or look "
        "for NaN/inf in the images or ground truth, then run again (it resumes from the last "
        "checkpoint)."
    )
