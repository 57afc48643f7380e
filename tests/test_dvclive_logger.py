"""The training stages' DVCLive logger (stages/dvclive_logger.py), with real DVCLive in a tmp dir.

The stage scripts import their modules by name (their folder is first on sys.path when DVC runs
`python stages/<stage>.py`); tests/stage_scripts.py puts that folder on sys.path the same way.
"""

import csv
import json

import pytest
from stage_scripts import stage_module

DVCLiveLogger = stage_module("dvclive_logger").DVCLiveLogger

PARTS = {"disp": 2.0, "depth_fg": 1.5, "depth_bg": 0.5, "total": 3.0}


@pytest.fixture(autouse=True)
def outside_any_repository(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # DVCLive looks for a DVC repository from the working dir


def read_tsv(path) -> list[dict]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle, delimiter="\t"))


def steps_of(live_dir, name: str) -> list[int]:
    return [int(row["step"]) for row in read_tsv(live_dir / "plots" / "metrics" / f"{name}.tsv")]


def log_run(live_dir, resume_step: int, last_step: int, steps_per_epoch: int = 2,
            close: bool = True) -> DVCLiveLogger:
    """What the trainer calls for steps resume_step+1 .. last_step, logging every step."""
    logger = DVCLiveLogger(live_dir)
    logger.start(resume_step)
    for step in range(resume_step + 1, last_step + 1):
        logger.log_step(step, {**PARTS, "total": float(step)}, 1e-3)
        if step % steps_per_epoch == 0:
            logger.log_epoch(step // steps_per_epoch, step, PARTS, 1e-3)
    if close:
        logger.close(ok=True)
    return logger


def test_steps_and_epochs_become_dvclive_rows_and_a_summary(tmp_path):
    live_dir = tmp_path / "live"
    log_run(live_dir, 0, 4)
    loss = read_tsv(live_dir / "plots/metrics/train/loss.tsv")
    assert [(int(row["step"]), float(row["loss"])) for row in loss] == [(1, 1.0), (2, 2.0),
                                                                          (3, 3.0), (4, 4.0)]
    names = {path.relative_to(live_dir / "plots/metrics").as_posix()
             for path in (live_dir / "plots/metrics").rglob("*.tsv")}
    assert names == {f"{prefix}/{name}.tsv" for prefix in ("train", "epoch")
                     for name in ("loss", "disp", "depth_fg", "depth_bg", "lr")} | {
        "epoch/epoch.tsv"}
    assert steps_of(live_dir, "epoch/loss") == [2, 4]
    assert [row["epoch"] for row in read_tsv(live_dir / "plots/metrics/epoch/epoch.tsv")] == [
        "1", "2"]
    summary = json.loads((live_dir / "metrics.json").read_text())
    assert summary["step"] == 4 and summary["epoch"]["epoch"] == 2
    assert summary["train"]["loss"] == 4.0 and summary["epoch"]["loss"] == 3.0
    assert not (live_dir / "dvc.yaml").exists()  # the stages declare their outputs themselves


def test_a_resumed_run_drops_the_rows_after_its_step_and_logs_each_step_once(tmp_path):
    live_dir = tmp_path / "live"
    log_run(live_dir, 0, 5, close=False)  # killed in epoch 3, after step 5; checkpoint at 4
    assert steps_of(live_dir, "train/loss") == [1, 2, 3, 4, 5]
    log_run(live_dir, 4, 6)
    assert steps_of(live_dir, "train/loss") == [1, 2, 3, 4, 5, 6]
    assert [float(row["loss"]) for row in read_tsv(live_dir / "plots/metrics/train/loss.tsv")] \
        == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    assert steps_of(live_dir, "epoch/loss") == [2, 4, 6]


def test_a_fresh_run_clears_an_earlier_log(tmp_path):
    live_dir = tmp_path / "live"
    log_run(live_dir, 0, 4)
    log_run(live_dir, 0, 2)  # a phase started over
    assert steps_of(live_dir, "train/loss") == [1, 2]


def test_close_after_an_error_closes_the_dvc_repository_without_ending(tmp_path):
    from dvc.repo import Repo

    Repo.init(tmp_path, no_scm=True).close()
    logger = log_run(tmp_path / "live", 0, 1, close=False)
    closed = []
    logger.live._dvc_repo.close = lambda: closed.append(True)
    logger.live.end = lambda: pytest.fail("end() after an error")
    logger.close(ok=False)
    assert closed == [True]


def test_close_before_start_does_nothing(tmp_path):
    DVCLiveLogger(tmp_path / "live").close(ok=False)
    assert not (tmp_path / "live").exists()
