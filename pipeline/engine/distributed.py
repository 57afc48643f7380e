"""Multi-process training with torchrun and DistributedDataParallel.

Launch: `torchrun --nproc_per_node N stages/pretrain.py` (or any script calling
pipeline.engine.train). torchrun sets WORLD_SIZE, RANK and LOCAL_RANK; with WORLD_SIZE > 1 the
trainer joins the process group (NCCL on CUDA, gloo on the CPU), takes its share of each epoch
through a DistributedSampler, wraps the model in DDP, and lets rank 0 alone log and write files.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel


@dataclass(frozen=True)
class DistributedContext:
    """Where this process stands: rank among world_size processes, its device."""

    rank: int = 0
    local_rank: int = 0
    world_size: int = 1
    owns_process_group: bool = False  # True when this context created the group (and ends it)

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def launched_with_torchrun() -> bool:
    """True in a process started by torchrun with more than one process."""
    return int(os.environ.get("WORLD_SIZE", "1")) > 1


def init_distributed(device: torch.device) -> DistributedContext:
    """Join the torchrun process group (if launched that way); a single-process context otherwise.

    `device` picks the backend: NCCL for CUDA, gloo for the CPU. A group the caller already
    created is used as it is (and left for the caller to destroy).
    """
    if not launched_with_torchrun():
        return DistributedContext()
    for name in ("RANK", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        if name not in os.environ:
            raise RuntimeError(
                f"WORLD_SIZE > 1 but {name} is not set: launch multi-process training with "
                "torchrun --nproc_per_node N <script>"
            )
    rank, local_rank = int(os.environ["RANK"]), int(os.environ["LOCAL_RANK"])
    world_size = int(os.environ["WORLD_SIZE"])
    owns_group = not dist.is_initialized()
    if owns_group:
        if device.type == "cuda":
            torch.cuda.set_device(local_rank)
        backend = "nccl" if device.type == "cuda" else "gloo"
        dist.init_process_group(backend=backend, rank=rank, world_size=world_size)
    return DistributedContext(rank=rank, local_rank=local_rank, world_size=world_size,
                              owns_process_group=owns_group)


def wrap_model(model: torch.nn.Module, context: DistributedContext,
               device: torch.device) -> torch.nn.Module:
    """The model in DDP when distributed (gradients all-reduced), else the model itself."""
    if not context.enabled:
        return model
    device_ids = [device.index] if device.type == "cuda" else None
    return DistributedDataParallel(model, device_ids=device_ids)


def unwrap_model(model: torch.nn.Module) -> torch.nn.Module:
    return model.module if isinstance(model, DistributedDataParallel) else model


def per_process_batch_size(batch_size: int, context: DistributedContext) -> int:
    """This process's share of the global batch; the global batch must split evenly."""
    if batch_size % context.world_size:
        raise ValueError(
            f"batch_size {batch_size} does not split over {context.world_size} processes: "
            f"use a multiple of {context.world_size}"
        )
    return batch_size // context.world_size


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


def barrier(context: DistributedContext) -> None:
    if context.enabled:
        dist.barrier()


def teardown(context: DistributedContext) -> None:
    """Leave the process group if this context created it."""
    if context.enabled and context.owns_process_group and dist.is_initialized():
        dist.destroy_process_group()
