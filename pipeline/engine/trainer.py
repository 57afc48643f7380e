"""The training loop: Adam + MultiStepLR, a checkpoint every epoch, exact resume, optional DDP.

    train(model_config, train_config, loss_config, dataset, work_dir) -> work_dir/model.pt

Files in work_dir:
- checkpoint.pt after every epoch (see pipeline.engine.training_checkpoint), written atomically. A run
  started again with a checkpoint.pt in its work dir resumes after the last finished epoch; on
  the CPU with the same settings it ends with bitwise the same weights as a run never stopped
  (every random draw comes from the seed and the epoch: the shuffling generator is re-seeded
  each epoch and the dataset derives its crops from (seed, epoch, index); the RNG states are
  restored too, for anything else that draws). On CUDA the run is seeded the same way but some
  kernels (atomic adds in backward) are not bitwise deterministic.
- model.pt at the end: {"state_dict", "model_config"}.
- train_summary.json at the end: final losses, steps, seconds, world size.

A NaN or infinite loss stops the run with TrainingDivergedError before the step is taken; the
last checkpoint (that of the last finished epoch) is left as it was.

Multi-GPU: launch the calling script with torchrun; with WORLD_SIZE > 1 the loop runs under
DDP (pipeline.engine.distributed) and rank 0 alone logs and writes files.
"""

from __future__ import annotations

import csv
import json
import os
import random
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, RandomSampler
from torch.utils.data.distributed import DistributedSampler
from tqdm import tqdm

from pipeline.engine import distributed
from pipeline.engine.training_checkpoint import (
    CHECKPOINT_NAME,
    MODEL_NAME,
    SUMMARY_NAME,
    atomic_torch_save,
    check_settings,
    load_training_checkpoint,
    restore_rng_states,
    rng_states,
    run_settings,
    save_model,
)
from pipeline.engine.training_config import ModelConfig, TrainConfig, build_model
from pipeline.errors import UserError
from pipeline.losses import LossConfig, stereo_loss
from pipeline.models import load_psmnet_checkpoint
from pipeline.runtime import resolve_device, use_deterministic_algorithms

ADAM_BETAS = (0.9, 0.999)  # PSMNet's and the paper's


class TrainingDivergedError(UserError, RuntimeError):
    """The loss became NaN or infinite."""


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)  # seeds every CUDA device too


def epoch_seed(seed: int, epoch: int) -> int:
    """The shuffling seed of one epoch: a function of (seed, epoch) only, so resume repeats it."""
    return int(np.random.SeedSequence([seed, epoch]).generate_state(1)[0])


def _to_device(batch: dict, device: torch.device) -> dict:
    non_blocking = device.type == "cuda"
    return {key: value.to(device, non_blocking=non_blocking) if torch.is_tensor(value) else value
            for key, value in batch.items()}


def _drop_live_rows_after(live_dir, step: int) -> None:
    """Remove DVCLive history rows logged after `step` (by a run killed after its last
    checkpoint), so the resumed run does not log those steps twice."""
    for tsv in (Path(live_dir) / "plots" / "metrics").rglob("*.tsv"):
        with open(tsv, newline="", encoding="utf-8") as handle:
            rows = list(csv.reader(handle, delimiter="\t"))
        if not rows or "step" not in rows[0]:
            continue
        step_column = rows[0].index("step")
        kept = [rows[0]] + [row for row in rows[1:] if int(row[step_column]) <= step]
        with open(tsv, "w", newline="", encoding="utf-8") as handle:
            csv.writer(handle, delimiter="\t", lineterminator=os.linesep).writerows(kept)


def _open_live(live_dir, resume: bool, step: int):
    from dvclive import Live  # here: DVCLive is only needed when logging is asked for

    if resume:
        _drop_live_rows_after(live_dir, step)
    # the caller declares metrics and plots in its dvc.yaml: no dvc.yaml rewrite, no experiment
    live = Live(dir=str(live_dir), dvcyaml=None, save_dvc_exp=False, resume=resume)
    live.step = step
    return live


def _close_live(live) -> None:
    """Close the DVC repository DVCLive opened. Left open after an error, the traceback keeps
    it alive until interpreter shutdown, where its git pack files' finalisers fail with
    "ImportError: sys.meta_path is None" lines after the real message."""
    repo = getattr(live, "_dvc_repo", None)
    if repo is not None:
        repo.close()


def _mean_parts(parts: dict, context, device) -> dict:
    """The loss parts averaged over processes, so every rank sees (and decides on) the same."""
    if not context.enabled:
        return parts
    names = list(parts)
    values = torch.tensor([parts[name] for name in names], dtype=torch.float64, device=device)
    return dict(zip(names, distributed.mean_over_processes(values, context).tolist()))


def _log_parts(live, prefix: str, step: int, parts: dict, lr: float) -> None:
    """DVCLive rows <prefix>/loss (the total), <prefix>/<part>, <prefix>/lr at `step`."""
    live.step = step
    for name, value in parts.items():
        live.log_metric(f"{prefix}/{'loss' if name == 'total' else name}", value)
    live.log_metric(f"{prefix}/lr", lr)


def _make_loader(dataset, train_config: TrainConfig, context, device):
    """DataLoader with a per-epoch seeded shuffle (RandomSampler or DistributedSampler)."""
    batch_size = distributed.per_process_batch_size(train_config.batch_size, context)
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


def _check_dataset(dataset, train_config: TrainConfig) -> None:
    crop = getattr(dataset, "crop_size", None)
    if crop is not None and tuple(crop) != tuple(train_config.crop):
        raise ValueError(
            f"the dataset crops {tuple(crop)} but the train config says crop "
            f"{tuple(train_config.crop)}: build StereoTrainingDataset with crop_size=config.crop"
        )


def train(model_config: ModelConfig, train_config: TrainConfig, loss_config: LossConfig,
          dataset, work_dir, init_weights=None, live_dir=None, inputs=None) -> Path:
    """Train (or resume training) a PSMNet and return the path of its final weights, model.pt.

    dataset: a torch Dataset of "Training batches" dicts (StereoTrainingDataset), with
    set_epoch(epoch) for per-epoch crops. init_weights: a model.pt or PSMNet checkpoint to start
    from (pretrain -> finetune); ignored when resuming. live_dir: DVCLive folder (None: no
    DVCLive logging). inputs: content fingerprints of the data behind `dataset` (see
    pipeline.fingerprint), part of the checkpoint's fingerprint, so that a checkpoint of other
    data is refused like one of other settings. Raises CheckpointMismatchError for a checkpoint of other settings and
    TrainingDivergedError for a NaN/inf loss.
    """
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = resolve_device(train_config.device, local_rank)
    context = distributed.init_distributed(device)
    try:
        return _train(model_config, train_config, loss_config, dataset, Path(work_dir),
                      init_weights, live_dir, inputs, device, context)
    finally:
        distributed.teardown(context)


def _train(model_config, train_config, loss_config, dataset, work_dir, init_weights, live_dir,
           inputs, device, context) -> Path:
    _check_dataset(dataset, train_config)
    checkpoint_path = work_dir / CHECKPOINT_NAME
    settings = run_settings(model_config, train_config, loss_config, len(dataset), init_weights,
                            inputs)

    seed_everything(train_config.seed)
    use_deterministic_algorithms()
    model = build_model(model_config)
    checkpoint = None
    if checkpoint_path.is_file():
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
    use_amp = train_config.amp and device.type == "cuda"  # the CPU always runs in float32
    scaler = torch.amp.GradScaler(device.type, enabled=use_amp)

    start_epoch, global_step, seconds_before, epoch_parts = 0, 0, 0.0, {}
    if checkpoint is not None:
        optimizer.load_state_dict(checkpoint["optimizer"])
        scheduler.load_state_dict(checkpoint["scheduler"])
        if checkpoint["scaler"]:  # empty when saved with AMP off
            scaler.load_state_dict(checkpoint["scaler"])
        restore_rng_states(checkpoint["rng"])
        start_epoch, global_step = checkpoint["epoch"], checkpoint["step"]
        seconds_before, epoch_parts = checkpoint["seconds"], checkpoint["epoch_parts"]
        del checkpoint  # the model's copy lives on; free the CPU copy

    model = distributed.wrap_model(model, context, device)
    loader, sampler, generator = _make_loader(dataset, train_config, context, device)
    steps_per_epoch = len(loader)
    if train_config.steps_per_epoch is not None:
        steps_per_epoch = min(steps_per_epoch, train_config.steps_per_epoch)

    live = None
    if live_dir is not None and context.is_main:
        live = _open_live(live_dir, resume=start_epoch > 0, step=global_step)

    started = time.perf_counter()
    progress = tqdm(total=(train_config.epochs - start_epoch) * steps_per_epoch, desc="train",
                    unit="step", disable=not context.is_main, dynamic_ncols=True)
    try:
        for epoch in range(start_epoch, train_config.epochs):
            if hasattr(dataset, "set_epoch"):
                dataset.set_epoch(epoch)
            if isinstance(sampler, DistributedSampler):
                sampler.set_epoch(epoch)
            else:
                generator.manual_seed(epoch_seed(train_config.seed, epoch))
            model.train()
            lr = optimizer.param_groups[0]["lr"]
            sums = {}
            for step_in_epoch, batch in enumerate(loader):
                if step_in_epoch >= steps_per_epoch:
                    break
                batch = _to_device(batch, device)
                with torch.autocast(device_type=device.type, dtype=torch.float16, enabled=use_amp):
                    outputs = model(batch["left"], batch["right"])
                    total, parts = stereo_loss(outputs, batch, loss_config)
                parts = _mean_parts(parts, context, device)
                if not all(np.isfinite(list(parts.values()))):  # before the step: weights stay good
                    raise TrainingDivergedError(_divergence_message(
                        parts, epoch, step_in_epoch, global_step, train_config, checkpoint_path))

                optimizer.zero_grad(set_to_none=True)
                scaler.scale(total).backward()
                scaler.step(optimizer)
                scaler.update()
                global_step += 1
                for name, value in parts.items():
                    sums[name] = sums.get(name, 0.0) + value

                if global_step % train_config.log_every == 0:
                    progress.set_postfix(epoch=epoch + 1, loss=f"{parts['total']:.4f}")
                    if live is not None:
                        _log_parts(live, "train", global_step, parts, lr)
                progress.update(1)

            epoch_parts = {name: value / steps_per_epoch for name, value in sums.items()}
            scheduler.step()
            if live is not None:
                _log_parts(live, "epoch", global_step, epoch_parts, lr)
                live.log_metric("epoch/epoch", epoch + 1)
                live.make_summary()
            if context.is_main:
                atomic_torch_save({
                    "model": distributed.unwrap_model(model).state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "scheduler": scheduler.state_dict(),
                    "scaler": scaler.state_dict(),
                    "rng": rng_states(),
                    "epoch": epoch + 1,  # epochs finished
                    "step": global_step,
                    "seconds": seconds_before + time.perf_counter() - started,
                    "epoch_parts": epoch_parts,
                    "settings": settings,
                }, checkpoint_path)
    except BaseException:
        if live is not None:
            _close_live(live)
        raise
    finally:
        progress.close()

    # DDP: BatchNorm statistics differ after each rank's last forward; make replicas equal
    distributed.broadcast_buffers(model, context)
    replica_difference = distributed.max_replica_difference(model, context)
    if replica_difference != 0.0:
        raise RuntimeError(f"DDP replicas ended with different weights (max |diff| "
                           f"{replica_difference}): a rank trained on other settings or data")

    model_path = work_dir / MODEL_NAME
    if context.is_main:
        save_model(model_path, distributed.unwrap_model(model).state_dict(), model_config)
        summary = {
            "epochs": train_config.epochs,
            "steps": global_step,
            "steps_per_epoch": steps_per_epoch,
            "seconds": round(seconds_before + time.perf_counter() - started, 3),
            "final_loss": epoch_parts.get("total"),
            "final_parts": epoch_parts,
            "resumed_from_epoch": start_epoch if start_epoch > 0 else None,
            "world_size": context.world_size,
            "replica_max_abs_diff": replica_difference,
            "device": str(device),
        }
        (work_dir / SUMMARY_NAME).write_text(json.dumps(summary, indent=2) + "\n")
        if live is not None:
            live.end()
            _close_live(live)
    distributed.barrier(context)  # other ranks return once model.pt exists
    return model_path


def read_train_summary(work_dir) -> dict:
    """The train_summary.json a finished run left in work_dir."""
    return json.loads((Path(work_dir) / SUMMARY_NAME).read_text())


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
