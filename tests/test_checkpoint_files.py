"""The helpers every checkpoint file goes through (pipeline/checkpoint_files.py), on real files."""

import random
import threading

import pytest
import torch

from pipeline.checkpoint_files import atomic_torch_save, differing_settings, set_python_random_state


def test_atomic_save_writes_a_loadable_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "deeper" / "model.pt"
    atomic_torch_save({"weight": torch.arange(6.0).reshape(2, 3), "step": 7}, path)
    loaded = torch.load(path, weights_only=True)
    assert loaded["step"] == 7 and torch.equal(loaded["weight"], torch.arange(6.0).reshape(2, 3))
    assert sorted(item.name for item in path.parent.iterdir()) == ["model.pt"]


def test_a_failed_save_keeps_the_previous_file_and_removes_its_temporary(tmp_path):
    path = tmp_path / "checkpoint.pt"
    atomic_torch_save({"step": 1}, path)
    with pytest.raises(TypeError, match="pickle"):  # a lock cannot be pickled: the save fails midway
        atomic_torch_save({"step": 2, "lock": threading.Lock()}, path)
    assert torch.load(path, weights_only=True) == {"step": 1}
    assert sorted(item.name for item in tmp_path.iterdir()) == ["checkpoint.pt"]


@pytest.mark.parametrize("generator", [random, random.Random(3)], ids=["module", "instance"])
def test_python_random_state_survives_a_weights_only_round_trip(tmp_path, generator):
    state = generator.getstate()
    expected = [generator.random() for _ in range(5)]
    atomic_torch_save({"rng": state}, tmp_path / "rng.pt")
    stored = torch.load(tmp_path / "rng.pt", weights_only=True)["rng"]
    generator.random()  # move on, so that only restoring can give the same draws again
    set_python_random_state(generator, stored)
    assert [generator.random() for _ in range(5)] == expected


def test_differing_settings_names_changed_added_and_removed_keys_sorted():
    stored = {"train.lr": 0.001, "model.maxdisp": 192, "input.code": "abc", "old.key": 1}
    current = {"train.lr": 0.0005, "model.maxdisp": 192, "input.code": "abd", "new.key": 2}
    assert differing_settings(stored, current) == ["input.code", "new.key", "old.key", "train.lr"]
    assert differing_settings(stored, dict(stored)) == []
