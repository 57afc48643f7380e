"""Multi-process training with DistributedDataParallel: the model, the batch and the replicas.

Launch: `torchrun --nproc_per_node N stages/train.py pretrain` (or any script calling
pipeline.engine.trainer.train). The trainer joins the process group through
pipeline.runtime.init_distributed, takes its share of each epoch through a DistributedSampler,
wraps the model in DDP (here), and lets rank 0 alone log and write files.
"""

from __future__ import annotations

import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel

from pipeline.runtime import DistributedContext


def wrap_model(model: torch.nn.Module, context: DistributedContext,
               device: torch.device) -> torch.nn.Module:
    """The model in DDP when distributed (gradients all-reduced), else the model itself."""
    if not context.enabled:
        return model
    device_ids = [device.index] if device.type == "cuda" else None
    return DistributedDataParallel(model, device_ids=device_ids)


def unwrap_model(model: torch.nn.Module) -> torch.nn.Module:
    return model.module if isinstance(model, DistributedDataParallel) else model


def per_process_batch_size(batch_size: int, world_size: int) -> int:
    """Each process's share of the global batch; the global batch must split evenly."""
    if batch_size % world_size:
        raise ValueError(
            f"batch_size {batch_size} does not split over {world_size} processes: "
            f"use a multiple of {world_size}"
        )
    return batch_size // world_size


def mean_over_processes(values: torch.Tensor, context: DistributedContext) -> torch.Tensor:
    """The mean of a tensor over all processes (itself when single-process)."""
    if not context.enabled:
        return values
    values = values.clone()
    dist.all_reduce(values, op=dist.ReduceOp.SUM)
    return values / context.world_size


def broadcast_buffers(model: torch.nn.Module, context: DistributedContext) -> None:
    """Copy rank 0's buffers (BatchNorm running statistics) to every rank.

    DDP broadcasts them at the start of each forward pass, so after the last step each rank
    holds the statistics of its own last batch; this makes the replicas identical again.
    """
    if not context.enabled:
        return
    for buffer in unwrap_model(model).buffers():
        dist.broadcast(buffer.data, src=0)


def max_replica_difference(model: torch.nn.Module, context: DistributedContext) -> float:
    """Largest |difference| between this rank's parameters and buffers and any other rank's."""
    if not context.enabled:
        return 0.0
    state = unwrap_model(model).state_dict()
    flat = torch.cat([value.detach().double().flatten() for value in state.values()
                      if value.is_floating_point()])
    gathered = [torch.empty_like(flat) for _ in range(context.world_size)]
    dist.all_gather(gathered, flat)
    return max(float((other - flat).abs().max()) for other in gathered)
