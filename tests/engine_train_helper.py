"""A tiny training run in its own process, for the resume-after-kill and DDP tests.

    python tests/engine_train_helper.py DATA_ROOT WORK_DIR [--epochs N] [--batch-size B] [--lr LR]
                                        [--live-dir DIR] [--summary-json FILE]
                                        [--stall-epoch E --stall-marker FILE]
    torchrun --standalone --nproc_per_node 2 tests/engine_train_helper.py DATA_ROOT WORK_DIR

--stall-epoch E: in epoch E (0-based) the dataset creates FILE and then blocks on the first
item of the second batch, so the process sits mid-epoch, after one optimizer step of that
epoch, until it is killed. The stall only delays; it changes no data, so a run without it
trains on exactly the same batches.

--live-dir DIR: log with the stages' DVCLive logger (stages/dvclive_logger.py) into DIR.
--summary-json FILE: rank 0 writes the run's summary (TrainingResult.summary()) to FILE.

--replica-check-dir DIR (under torchrun): the helper joins the process group itself (so train()
leaves it open), and after training checks pipeline.engine.distributed.max_replica_difference
on the saved weights, unchanged and with rank 1's copy perturbed; each rank writes its two
figures and the summary its train() returned to DIR/rank<R>.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch

from pipeline.datasets import make_reader
from pipeline.datasets.training import StereoTrainingDataset
from pipeline.engine import distributed
from pipeline.engine.trainer import train
from pipeline.engine.training_config import build_model
from pipeline.models import load_psmnet_checkpoint
from pipeline.runtime import init_distributed

PROJECT = Path(__file__).resolve().parents[1]
STAGES = PROJECT / "stages"

# The tiny settings every engine test trains with (tests import them from here); they live in
# bench/bench_common.py, which bench/device_check.py trains with as well.
sys.path.insert(0, str(PROJECT / "bench"))
from bench_common import TINY_LOSS, TINY_MODEL, TINY_TRAIN


class StallingDataset(StereoTrainingDataset):
    """Blocks on the first item of the second batch of epoch `stall_epoch` (see module doc)."""

    def __init__(self, *args, stall_epoch: int, batch_size: int, marker: Path, **kwargs):
        super().__init__(*args, **kwargs)
        self.stall_epoch = stall_epoch
        self.batch_size = batch_size
        self.marker = marker
        self.items_this_epoch = 0

    def set_epoch(self, epoch: int) -> None:
        super().set_epoch(epoch)
        self.items_this_epoch = 0

    def __getitem__(self, index: int) -> dict:
        if self.epoch == self.stall_epoch and self.items_this_epoch == self.batch_size:
            self.marker.touch()
            time.sleep(600)
        self.items_this_epoch += 1
        return super().__getitem__(index)


def live_logger(live_dir):
    """The pretrain/finetune stages' DVCLive logger writing into live_dir (None: none)."""
    if live_dir is None:
        return None
    sys.path.insert(0, str(STAGES))  # as `python stages/train.py` finds its modules
    from dvclive_logger import DVCLiveLogger

    return DVCLiveLogger(live_dir)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("data_root")
    parser.add_argument("work_dir")
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=2)
    parser.add_argument("--lr", type=float, default=TINY_TRAIN.lr)
    parser.add_argument("--stall-epoch", type=int, default=None)
    parser.add_argument("--stall-marker", type=Path, default=None)
    parser.add_argument("--live-dir", default=None)
    parser.add_argument("--summary-json", type=Path, default=None)
    parser.add_argument("--replica-check-dir", type=Path, default=None)
    args = parser.parse_args()

    train_config = replace(TINY_TRAIN, epochs=args.epochs, batch_size=args.batch_size, lr=args.lr)
    reader = make_reader("kitti2015", args.data_root)
    dataset_options = {"crop_size": train_config.crop, "seed": train_config.seed,
                       "use_dataset_foreground": True}
    if args.stall_epoch is None:
        dataset = StereoTrainingDataset(reader, **dataset_options)
    else:
        dataset = StallingDataset(reader, stall_epoch=args.stall_epoch,
                                  batch_size=train_config.batch_size, marker=args.stall_marker,
                                  **dataset_options)
    if args.replica_check_dir is None:
        result = train(TINY_MODEL, train_config, TINY_LOSS, dataset, args.work_dir,
                       logger=live_logger(args.live_dir))
        if args.summary_json is not None and os.environ.get("RANK", "0") == "0":
            args.summary_json.write_text(json.dumps(result.summary(), indent=2) + "\n")
        return

    context = init_distributed(torch.device("cpu"))
    result = train(TINY_MODEL, train_config, TINY_LOSS, dataset, args.work_dir)
    model = build_model(TINY_MODEL)
    load_psmnet_checkpoint(result.model_path, model)
    unchanged = distributed.max_replica_difference(model, context)
    if context.rank == 1:
        with torch.no_grad():
            next(model.parameters()).add_(0.25)
    perturbed = distributed.max_replica_difference(model, context)
    args.replica_check_dir.mkdir(parents=True, exist_ok=True)
    check = {"unchanged": unchanged, "perturbed": perturbed, "world_size": context.world_size,
             "summary": result.summary()}
    (args.replica_check_dir / f"rank{context.rank}.json").write_text(json.dumps(check))
    torch.distributed.destroy_process_group()


if __name__ == "__main__":
    main()
