"""Activation checkpointing for training: keep a block's input, recompute its inside in backward.

A training step's memory is mostly what autograd keeps for backward: the 3D cost aggregation's
volumes of C channels after every convolution, BatchNorm and ReLU, and the 2D feature
extractor's 25 residual blocks per image. PSMNet checkpoints each image's feature extraction
and each block of the aggregation (pipeline/models/psmnet.py). Checkpointed, a block keeps only
its input and output and runs its forward a second time during backward: less memory for more
time (bench/README.md, section 1). The gradients are those of the plain run.

One catch: BatchNorm in training mode updates its running statistics on every forward, so the
recomputation would update them twice. During the recomputation every BatchNorm's momentum is
0 (running = 1 * running + 0 * batch: unchanged) and its batch counter is put back afterwards,
so the running statistics and the state_dict are those of the plain run.
"""

from __future__ import annotations

import contextlib

from torch import nn
from torch.utils.checkpoint import checkpoint


@contextlib.contextmanager
def batchnorm_statistics_kept(model: nn.Module):
    """Within: BatchNorm layers of `model` normalise with batch statistics as usual but leave
    their running statistics and batch counters as they were."""
    layers = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    saved = [(layer, layer.momentum, int(layer.num_batches_tracked)) for layer in layers]
    for layer in layers:
        layer.momentum = 0.0
    try:
        yield
    finally:
        for layer, momentum, batches in saved:
            layer.momentum = momentum
            layer.num_batches_tracked.fill_(batches)


def checkpointed(model: nn.Module, function, *inputs):
    """function(*inputs) under torch.utils.checkpoint, `model`'s BatchNorm statistics kept in
    the recomputation."""
    return checkpoint(function, *inputs, use_reentrant=False,
                      context_fn=lambda: (contextlib.nullcontext(),
                                          batchnorm_statistics_kept(model)))
