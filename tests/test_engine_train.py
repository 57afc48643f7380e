"""The training engine: a short run, exact resume after SIGKILL, NaN stop, stale checkpoints,
starting from other weights, what the logger hears. Tiny PSMNet (width 8, one hourglass, D32)
on 32x64 crops."""

from __future__ import annotations

import csv
import hashlib
import json
import shutil
import subprocess
import sys
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest
import torch
from engine_train_helper import TINY_LOSS, TINY_MODEL, TINY_TRAIN, live_logger
from process_helpers import kill_once_exists

from pipeline.datasets import make_reader
from pipeline.datasets.synthetic import SynthConfig, render_dataset
from pipeline.datasets.training import StereoTrainingDataset
from pipeline.engine.trainer import (
    TrainingDivergedError,
    TrainingResult,
    process_batch_size,
    seed_everything,
    train,
)
from pipeline.engine.training_checkpoint import CheckpointMismatchError, load_training_checkpoint
from pipeline.engine.training_config import build_model
from pipeline.models import load_psmnet_checkpoint, read_state_dict
from pipeline.runtime import PrecisionError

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
def finished(data_root, tmp_path_factory) -> TrainingResult:
    """An uninterrupted 2-epoch run (2 steps per epoch), logged with the stages' DVCLive logger."""
    work_dir = tmp_path_factory.mktemp("uninterrupted")
    return train(TINY_MODEL, TINY_TRAIN, TINY_LOSS, make_dataset(data_root), work_dir,
                 logger=live_logger(work_dir / "live"))


@pytest.fixture(scope="module")
def finished_run(finished) -> Path:
    """The work dir of `finished`."""
    return finished.model_path.parent


def read_tsv(path) -> list[dict]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle, delimiter="\t"))


def sha256(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def test_short_run_writes_model_checkpoint_and_live_logs_and_returns_its_summary(finished,
                                                                                finished_run):
    assert finished.model_path == finished_run / "model.pt"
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
    assert finished.steps == 4 and finished.world_size == 1 and finished.resumed_from_epoch is None
    assert np.isfinite(finished.final_loss) and finished.final_loss > 0
    assert set(finished.final_parts) >= {"disp", "depth_fg", "depth_bg", "total"}
    assert finished.final_parts == checkpoint["epoch_parts"]
    summary = finished.summary()
    assert list(summary) == ["epochs", "steps", "steps_per_epoch", "seconds", "final_loss",
                             "final_parts", "resumed_from_epoch", "world_size",
                             "replica_max_abs_diff", "device", "precision"]
    assert json.loads(json.dumps(summary)) == summary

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
    # the marker: epoch 1 checkpointed, one step of epoch 2 taken
    kill_once_exists(process, marker, poll_s=0.2)
    assert load_training_checkpoint(work_dir / "checkpoint.pt")["epoch"] == 1
    assert not (work_dir / "model.pt").exists()

    result = train(TINY_MODEL, TINY_TRAIN, TINY_LOSS, make_dataset(data_root), work_dir,
                   logger=live_logger(work_dir / "live"))

    resumed = read_state_dict(work_dir / "model.pt")
    uninterrupted = read_state_dict(finished_run / "model.pt")
    assert resumed.keys() == uninterrupted.keys()
    for key in uninterrupted:
        assert torch.equal(resumed[key], uninterrupted[key]), key
    assert result.resumed_from_epoch == 1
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


@pytest.mark.parametrize("batch_size, crop", [(1, (32, 64)), (1, (256, 256)), (1, (32, 512)),
                                              (2, (32, 64)), (1, (512, 32))])
def test_the_batch_check_says_what_the_network_does_at_one_image(batch_size, crop):
    # the check is asked first, then the real network trains a step at that batch and crop
    config = replace(TINY_TRAIN, batch_size=batch_size, crop=crop)
    try:
        process_batch_size(config, world_size=1)
        refused = None
    except ValueError as error:
        refused = str(error)
    model = build_model(replace(TINY_MODEL, width=2)).train()
    left, right = torch.rand(2, batch_size, 3, *crop)
    try:
        model(left, right)
        network_fails = False
    except ValueError as error:
        assert "Expected more than 1 value per channel" in str(error)
        network_fails = True
    assert (refused is not None) == network_fails
    if refused:
        assert f"{crop[0]}x{crop[1]} crop" in refused and "2 or more per process" in refused


def test_one_image_per_process_is_refused_before_any_work(data_root, tmp_path):
    with pytest.raises(ValueError, match=r"batch_size 2 over 2 processes gives one image"):
        process_batch_size(TINY_TRAIN, world_size=2)
    with pytest.raises(ValueError, match=r"batch_size 2 does not split over 4 processes"):
        process_batch_size(TINY_TRAIN, world_size=4)
    with pytest.raises(ValueError, match=r"batch_size 1 gives one image per process"):
        train(TINY_MODEL, replace(TINY_TRAIN, batch_size=1), TINY_LOSS, make_dataset(data_root),
              tmp_path)
    assert not list(tmp_path.iterdir())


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
    # the key as a loss section spells it, not LossConfig's field name
    with pytest.raises(CheckpointMismatchError, match=r"loss\.lambda: 0\.6 -> 0\.5") as caught:
        train(TINY_MODEL, TINY_TRAIN, replace(TINY_LOSS, lam=0.5), make_dataset(data_root),
              tmp_path)
    assert "loss.lam:" not in str(caught.value)

    (tmp_path / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointMismatchError, match="not a training checkpoint") as caught:
        train(TINY_MODEL, TINY_TRAIN, TINY_LOSS, make_dataset(data_root), tmp_path)
    assert "weights_only" not in str(caught.value)  # never advise unsafe loading


def test_init_weights_start_from_another_run(finished_run, data_root, tmp_path):
    # lr 1e-12: Adam moves each weight by about 1e-12, so the result shows the starting point
    finetune = replace(TINY_TRAIN, epochs=1, lr=1e-12, steps_per_epoch=1)
    result = train(TINY_MODEL, finetune, TINY_LOSS, make_dataset(data_root), tmp_path,
                   init_weights=finished_run / "model.pt")
    start = read_state_dict(finished_run / "model.pt")
    model = build_model(TINY_MODEL)
    load_psmnet_checkpoint(result.model_path, model)
    for name, parameter in model.named_parameters():
        assert torch.allclose(parameter, start[name], atol=1e-8), name
    assert result.steps == 1


class RecordingLogger:
    """A TrainingLogger that keeps its calls."""

    def __init__(self):
        self.calls = []

    def start(self, resume_step):
        self.calls.append(("start", resume_step))

    def log_step(self, step, parts, lr):
        self.calls.append(("step", step, lr))

    def log_epoch(self, epoch, step, parts, lr):
        self.calls.append(("epoch", epoch, step, lr, parts))

    def close(self, ok):
        self.calls.append(("close", ok))


def test_the_logger_hears_every_log_every_steps_and_each_epoch(data_root, finished, tmp_path):
    logger = RecordingLogger()
    every_other = replace(TINY_TRAIN, log_every=2)  # not in the fingerprint: the same weights
    result = train(TINY_MODEL, every_other, TINY_LOSS, make_dataset(data_root), tmp_path,
                   logger=logger)
    assert [call[:3] for call in logger.calls] == [
        ("start", 0), ("step", 2, 1e-3), ("epoch", 1, 2), ("step", 4, pytest.approx(1e-4)),
        ("epoch", 2, 4), ("close", True)]
    epochs = [call for call in logger.calls if call[0] == "epoch"]
    assert [call[3] for call in epochs] == pytest.approx([1e-3, 1e-4])  # milestone (1,)
    assert epochs[-1][4] == result.final_parts == finished.final_parts


def test_a_resumed_run_logs_from_the_step_it_resumes(data_root, finished, tmp_path):
    train(TINY_MODEL, replace(TINY_TRAIN, epochs=1), TINY_LOSS, make_dataset(data_root), tmp_path)
    logger = RecordingLogger()
    train(TINY_MODEL, TINY_TRAIN, TINY_LOSS, make_dataset(data_root), tmp_path, logger=logger)
    assert [call[:3] for call in logger.calls] == [
        ("start", 2), ("step", 3, pytest.approx(1e-4)), ("step", 4, pytest.approx(1e-4)),
        ("epoch", 2, 4), ("close", True)]
    assert logger.calls[3][4] == finished.final_parts


def test_the_logger_is_closed_not_ok_on_an_error_and_untouched_by_a_refused_checkpoint(
        data_root, finished_run, tmp_path):
    logger = RecordingLogger()
    with pytest.raises(TrainingDivergedError):
        train(TINY_MODEL, TINY_TRAIN, TINY_LOSS, make_dataset(data_root, NaNFromEpoch),
              tmp_path / "diverging", logger=logger)
    assert [call[0] for call in logger.calls] == ["start", "step", "step", "epoch", "close"]
    assert logger.calls[-1] == ("close", False)

    (tmp_path / "refused").mkdir()
    shutil.copy(finished_run / "checkpoint.pt", tmp_path / "refused" / "checkpoint.pt")
    logger = RecordingLogger()
    with pytest.raises(CheckpointMismatchError):
        train(TINY_MODEL, replace(TINY_TRAIN, lr=5e-4), TINY_LOSS, make_dataset(data_root),
              tmp_path / "refused", logger=logger)
    assert logger.calls == []  # so a caller may start over with the same logger


def test_bf16_training_runs_and_differs_from_fp32_only_by_rounding(data_root, tmp_path):
    """runtime.precision bf16: the same steps under autocast, finite, close to the fp32 run
    (maxdisp 64: TINY_MODEL's depth-2 volume fails the bf16 check on some CPUs,
    tests/test_precision_check.py)."""
    model, loss = replace(TINY_MODEL, maxdisp=64), replace(TINY_LOSS, maxdisp=64)
    try:
        runs = {precision: train(model, replace(TINY_TRAIN, precision=precision), loss,
                                 make_dataset(data_root), tmp_path / precision, logger=None)
                for precision in ("fp32", "bf16")}
    except PrecisionError as refused:
        pytest.skip(f"bf16 is not used on this CPU: {refused}")
    assert runs["bf16"].precision == "bf16" and runs["fp32"].precision == "fp32"
    assert runs["fp32"].summary()["precision"] == "fp32"  # the training metrics record it
    fp32 = read_state_dict(runs["fp32"].model_path)
    bf16 = read_state_dict(runs["bf16"].model_path)
    moved = [key for key in fp32 if fp32[key].is_floating_point()
             and not torch.equal(fp32[key], bf16[key])]
    assert moved  # the precision acted
    assert all(torch.isfinite(bf16[key]).all() for key in moved)
    # a few Adam steps of lr 1e-3 from one init: the weights stay near each other
    weight = "dres0.0.0.weight"
    assert (fp32[weight] - bf16[weight]).abs().max() < 0.05


def test_activation_checkpointing_trains_bitwise_the_plain_weights(data_root, finished, tmp_path):
    result = train(TINY_MODEL, replace(TINY_TRAIN, activation_checkpointing=True), TINY_LOSS,
                   make_dataset(data_root), tmp_path, logger=None)
    plain, recomputed = read_state_dict(finished.model_path), read_state_dict(result.model_path)
    assert plain.keys() == recomputed.keys()
    assert all(torch.equal(plain[key], recomputed[key]) for key in plain)


def test_an_unknown_precision_is_refused_by_the_recipe():
    with pytest.raises(ValueError, match="precision 'half' is unknown"):
        replace(TINY_TRAIN, precision="half")
