"""Two-process DDP training on the CPU (gloo), launched with torchrun like a multi-GPU run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from engine_train_helper import TINY_MODEL, TINY_TRAIN

from pipeline.datasets.synthetic import SynthConfig, render_dataset
from pipeline.engine.trainer import seed_everything
from pipeline.engine.training_config import build_model
from pipeline.models import load_psmnet_checkpoint

HELPER = Path(__file__).with_name("engine_train_helper.py")


def test_two_process_gloo_run_saves_one_model_with_identical_replicas(tmp_path):
    data_root = tmp_path / "synth"
    render_dataset(data_root, SynthConfig(num_images=4, seed=2, height=48, width=128),
                   progress=False)
    work_dir = tmp_path / "work"
    torchrun = Path(sys.executable).with_name("torchrun")
    # global batch 4 = 2 per process: one step per epoch over the 4 images
    command = [str(torchrun), "--standalone", "--nproc_per_node", "2", str(HELPER),
               str(data_root), str(work_dir), "--epochs", "2", "--batch-size", "4",
               "--replica-check-dir", str(tmp_path / "replicas")]
    environment = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run(command, capture_output=True, text=True, timeout=300, env=environment,
                            check=False)
    assert result.returncode == 0, result.stderr[-3000:]

    # each rank's train() returns the summary; all but the time agree
    checks = [json.loads((tmp_path / "replicas" / f"rank{rank}.json").read_text())
              for rank in (0, 1)]
    summary = checks[0]["summary"]
    assert {**checks[1]["summary"], "seconds": None} == {**summary, "seconds": None}
    assert summary["world_size"] == 2
    assert summary["steps"] == 2 and summary["steps_per_epoch"] == 1
    # all-gathered from both ranks at the end of training: parameters and buffers bitwise equal
    assert summary["replica_max_abs_diff"] == 0.0
    # the same check, run by the helper on the saved weights, sees a change on one rank
    for check in checks:
        assert check["world_size"] == 2 and check["unchanged"] == 0.0
        assert check["perturbed"] == pytest.approx(0.25, rel=1e-5)  # float32 weights
    assert np.isfinite(summary["final_loss"])

    model = build_model(TINY_MODEL)
    load_psmnet_checkpoint(work_dir / "model.pt", model, strict=True)
    seed_everything(TINY_TRAIN.seed)
    initial = build_model(TINY_MODEL).state_dict()
    assert any(not torch.equal(initial[k], v) for k, v in model.state_dict().items())
    # rank 0 alone writes files: one checkpoint, no stray temporary files
    assert sorted(p.name for p in work_dir.iterdir()) == ["checkpoint.pt", "model.pt"]


def test_a_machine_whose_peer_never_comes_gives_up_at_the_rendezvous_timeout(tmp_path):
    """runtime.nnodes 2 and no second machine: torchrun stops after the join timeout the
    command sets, naming the rendezvous, instead of waiting for ever."""
    import socket
    import time

    from pipeline.runtime import torchrun_command

    with socket.socket() as probe:  # a free port for the rendezvous
        probe.bind(("localhost", 0))
        port = probe.getsockname()[1]
    script = tmp_path / "never.py"
    script.write_text("raise SystemExit('the training ran without its peer')\n")
    command = torchrun_command([str(script)], nproc_per_node=1, nnodes=2,
                               rendezvous=f"localhost:{port}", join_timeout_s=5)
    assert "join_timeout=5" in command
    started = time.monotonic()
    done = subprocess.run(command, capture_output=True, text=True, check=False, timeout=240)
    assert done.returncode != 0 and "the training ran" not in done.stderr
    assert "RendezvousTimeoutError" in done.stderr or "timed out" in done.stderr.lower()
    assert time.monotonic() - started < 200
