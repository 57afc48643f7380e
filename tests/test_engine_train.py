"""The training engine: a short run, exact resume after SIGKILL, NaN stop, stale checkpoints,
starting from other weights. Tiny PSMNet (width 8, one hourglass, D32) on 32x64 crops."""

from __future__ import annotations

import csv
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest
import torch
from engine_train_helper import TINY_LOSS, TINY_MODEL, TINY_TRAIN

from pipeline.datasets import make_reader
from pipeline.datasets.synthetic import SynthConfig, render_dataset
from pipeline.datasets.training import StereoTrainingDataset
from pipeline.engine.trainer import (
    TrainingDivergedError,
    read_train_summary,
    seed_everything,
    train,
)
from pipeline.engine.training_checkpoint import CheckpointMismatchError, load_training_checkpoint
from pipeline.engine.training_config import build_model
from pipeline.models import load_psmnet_checkpoint, read_state_dict

HELPER = Path(__file__).with_name("engine_train_helper.py")


@pytest.fixture(scope="module")
def data_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth")
    render_dataset(root, SynthConfig(num_images=4, seed=1, height=48, width=128), progress=False)
    return root


def make_dataset(root, dataset_class=StereoTrainingDataset, **options):
    return dataset_class(make_reader("kitti2015", root), crop_size=TINY_TRAIN.crop,
                         seed=TINY_TRAIN.seed, use_dataset_foreground=True, **options)


@pytest.fixture(scope="module")
def finished_run(data_root, tmp_path_factory) -> Path:
    """An uninterrupted 2-epoch run (2 steps per epoch), logged with DVCLive."""
    work_dir = tmp_path_factory.mktemp("uninterrupted")
    train(TINY_MODEL, TINY_TRAIN, TINY_LOSS, make_dataset(data_root), work_dir,
          live_dir=work_dir / "live")
    return work_dir


def read_tsv(path) -> list[dict]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle, delimiter="\t"))


def sha256(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def test_short_run_writes_model_checkpoint_summary_and_live_logs(finished_run):
    model = build_model(TINY_MODEL)
    load_psmnet_checkpoint(finished_run / "model.pt", model, strict=True)
    saved = torch.load(finished_run / "model.pt", weights_only=True)
    assert saved["model_config"] == asdict(TINY_MODEL)

    seed_everything(TINY_TRAIN.seed)
    initial = build_model(TINY_MODEL).state_dict()
    assert any(not torch.equal(initial[k], v) for k, v in model.state_dict().items()), \
        "training changed no weight"

    checkpoint = load_training_checkpoint(finished_run / "checkpoint.pt")
    assert checkpoint["epoch"] == 2 and checkpoint["step"] == 4
    summary = read_train_summary(finished_run)
    assert summary["steps"] == 4 and summary["world_size"] == 1
    assert np.isfinite(summary["final_loss"]) and summary["final_loss"] > 0
    assert set(summary["final_parts"]) >= {"disp", "depth_fg", "depth_bg", "total"}

    steps = [int(row["step"]) for row in read_tsv(finished_run / "live/plots/metrics/train/loss.tsv")]
    assert steps == [1, 2, 3, 4]
    # milestone (1,): the lr of epoch 2 is lr * gamma
    epoch_lr = [float(row["lr"]) for row in read_tsv(finished_run / "live/plots/metrics/epoch/lr.tsv")]
    assert epoch_lr == pytest.approx([1e-3, 1e-4])


def test_resume_after_sigkill_gives_bitwise_the_uninterrupted_weights(data_root, finished_run,
                                                                      tmp_path):
    work_dir, marker = tmp_path / "killed", tmp_path / "stalled"
    command = [sys.executable, str(HELPER), str(data_root), str(work_dir), "--epochs", "2",
               "--live-dir", str(work_dir / "live"), "--stall-epoch", "1",
               "--stall-marker", str(marker)]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300
        while not marker.exists():  # epoch 1 checkpointed, one step of epoch 2 taken
            assert process.poll() is None, process.stderr.read().decode()
            assert time.monotonic() < deadline, "the training subprocess never reached epoch 2"
            time.sleep(0.2)
    finally:
        os.kill(process.pid, signal.SIGKILL)
        process.wait()
        process.stderr.close()
    assert process.returncode == -signal.SIGKILL
    assert load_training_checkpoint(work_dir / "checkpoint.pt")["epoch"] == 1
    assert not (work_dir / "model.pt").exists()

    train(TINY_MODEL, TINY_TRAIN, TINY_LOSS, make_dataset(data_root), work_dir,
          live_dir=work_dir / "live")

    resumed = read_state_dict(work_dir / "model.pt")
    uninterrupted = read_state_dict(finished_run / "model.pt")
    assert resumed.keys() == uninterrupted.keys()
    for key in uninterrupted:
        assert torch.equal(resumed[key], uninterrupted[key]), key
    assert read_train_summary(work_dir)["resumed_from_epoch"] == 1
    # the step logged by the killed run after its checkpoint is not logged twice
    resumed_log = read_tsv(work_dir / "live/plots/metrics/train/loss.tsv")
    assert resumed_log == read_tsv(finished_run / "live/plots/metrics/train/loss.tsv")


class NaNFromEpoch(StereoTrainingDataset):
    """A real training dataset whose left images turn NaN from epoch `first_bad_epoch` on."""

    first_bad_epoch = 1

    def __getitem__(self, index):
        item = super().__getitem__(index)
        if self.epoch >= self.first_bad_epoch:
            item["left"][:, :4, :4] = float("nan")
        return item


def test_nan_loss_stops_with_a_clear_error_and_keeps_the_last_checkpoint(data_root, tmp_path):
    one_epoch = replace(TINY_TRAIN, epochs=1)
    train(TINY_MODEL, one_epoch, TINY_LOSS, make_dataset(data_root), tmp_path)
    checkpoint_hash = sha256(tmp_path / "checkpoint.pt")
    (tmp_path / "model.pt").unlink()

    with pytest.raises(TrainingDivergedError) as error:
        train(TINY_MODEL, TINY_TRAIN, TINY_LOSS, make_dataset(data_root, NaNFromEpoch), tmp_path)
    message = str(error.value)
    assert "epoch 2 of 2" in message and "step 1 of that epoch" in message
    assert "total=nan" in message and "left as it was" in message
    assert sha256(tmp_path / "checkpoint.pt") == checkpoint_hash
    assert not (tmp_path / "model.pt").exists()
    assert not list(tmp_path.glob(".*.tmp"))


def test_an_error_in_training_ends_with_its_message_not_shutdown_noise(data_root, tmp_path):
    # DVCLive opens the DVC repository; kept alive by the traceback, its git packs' finalisers
    # used to fail at interpreter shutdown with "ImportError: sys.meta_path is None" lines
    command = [sys.executable, str(HELPER), str(data_root), str(tmp_path / "work"),
               "--lr", "1e12", "--live-dir", str(tmp_path / "live")]
    result = subprocess.run(command, capture_output=True, text=True, check=False, timeout=300)
    assert result.returncode != 0
    assert result.stderr.rstrip().endswith("then run again (it resumes from the last checkpoint).")
    assert "sys.meta_path" not in result.stderr and "Exception ignored" not in result.stderr


def test_checkpoint_of_other_settings_is_refused_naming_them(finished_run, tmp_path, data_root):
    shutil.copy(finished_run / "checkpoint.pt", tmp_path / "checkpoint.pt")
    with pytest.raises(CheckpointMismatchError, match=r"train\.lr: 0\.001 -> 0\.0005.*Delete"):
        train(TINY_MODEL, replace(TINY_TRAIN, lr=5e-4), TINY_LOSS, make_dataset(data_root),
              tmp_path)
    with pytest.raises(CheckpointMismatchError, match=r"loss\.beta"):
        train(TINY_MODEL, TINY_TRAIN, replace(TINY_LOSS, beta=0.5), make_dataset(data_root),
              tmp_path)

    (tmp_path / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointMismatchError, match="not a training checkpoint") as caught:
        train(TINY_MODEL, TINY_TRAIN, TINY_LOSS, make_dataset(data_root), tmp_path)
    assert "weights_only" not in str(caught.value)  # never advise unsafe loading


def test_init_weights_start_from_another_run(finished_run, data_root, tmp_path):
    # lr 1e-12: Adam moves each weight by about 1e-12, so the result shows the starting point
    finetune = replace(TINY_TRAIN, epochs=1, lr=1e-12, steps_per_epoch=1)
    path = train(TINY_MODEL, finetune, TINY_LOSS, make_dataset(data_root), tmp_path,
                 init_weights=finished_run / "model.pt")
    start = read_state_dict(finished_run / "model.pt")
    result = build_model(TINY_MODEL)
    load_psmnet_checkpoint(path, result)
    for name, parameter in result.named_parameters():
        assert torch.allclose(parameter, start[name], atol=1e-8), name
    assert read_train_summary(tmp_path)["steps"] == 1
