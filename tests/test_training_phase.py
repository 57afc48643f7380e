"""A training phase resumes only the run its inputs define.

Real rendered images, real HDF5 mask caches, the tiny PSMNet of the engine tests: a finished
phase run again with the same inputs trains no step; with another mask cache, another split of
the same size, another dataset of the same size at the same path, or a checkpoint of other code,
it starts over and says which input changed; a cache made with other mask settings is refused.

The phase is the training stages' (stages/train.py: the restart policy is theirs), loaded by
tests/stage_scripts.py as DVC runs it.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from engine_train_helper import TINY_LOSS, TINY_MODEL, TINY_TRAIN
from stage_scripts import load_stage

from pipeline.datasets import make_reader
from pipeline.datasets.synthetic import SynthConfig, render_dataset
from pipeline.fingerprint import source_fingerprint
from pipeline.masks.store import (
    MaskCacheError,
    MaskEntry,
    MaskStore,
    cache_attrs,
    write_mask_store,
)

PROJECT = Path(__file__).resolve().parents[1]
run_training_phase = load_stage("train").run_training_phase  # stages/train.py

RECIPE = replace(TINY_TRAIN, epochs=1, steps_per_epoch=1)
MASK_SETTINGS = {"score_threshold": 0.2, "mask_threshold": 0.5, "classes": ["car"]}
NO_INSTANCES = {"boxes": np.zeros((0, 4)), "scores": np.zeros(0), "labels": np.zeros(0)}


def write_masks(path, reader, empty: bool = False, score_threshold: float = 0.2) -> None:
    """A mask cache of `reader`'s ground-truth foreground (or of empty masks)."""
    entries = {}
    for image_id in reader.ids:
        foreground = reader.load(image_id).foreground
        entries[image_id] = MaskEntry(mask=np.zeros_like(foreground) if empty else foreground,
                                      **NO_INSTANCES)
    attrs = cache_attrs("test", "weights-hash", score_threshold, 0.5, ["car"], "vehicles")
    write_mask_store(path, entries, attrs)


def render(root, seed: int) -> None:
    render_dataset(root, SynthConfig(num_images=4, seed=seed, height=48, width=128),
                   progress=False)


@pytest.fixture()
def phase(tmp_path):
    """Run a phase on tmp_path/data with masks tmp_path/masks.h5; returns its TrainingResult."""
    data = tmp_path / "data"
    render(data, seed=1)

    def run(ids=("000000_10", "000001_10"), **options):
        reader = make_reader("kitti2015", data, ids=list(ids))
        masks = tmp_path / "masks.h5"
        if not masks.exists():
            write_masks(masks, make_reader("kitti2015", data))
        return run_training_phase(reader, masks, TINY_MODEL, RECIPE, TINY_LOSS, tmp_path / "work",
                                  mask_settings=options.get("mask_settings", MASK_SETTINGS))

    return run, tmp_path


def test_the_same_inputs_resume_the_finished_run(phase, capsys):
    run, _ = phase
    first = run()
    assert first.steps == 1 and first.resumed_from_epoch is None
    again = run()
    assert again.resumed_from_epoch == 1 and again.steps == 1  # no step trained
    assert "Starting this phase over" not in capsys.readouterr().out


def test_a_replaced_mask_cache_starts_over_naming_it(phase, capsys):
    run, root = phase
    run()
    write_masks(root / "masks.h5", make_reader("kitti2015", root / "data"), empty=True)
    capsys.readouterr()
    result = run()
    out = capsys.readouterr().out
    assert "input.mask_cache" in out and "Starting this phase over" in out
    assert "Delete" not in out  # the library's advice; the stage starts over by itself
    assert result.resumed_from_epoch is None and result.steps == 1


def test_a_control_trains_with_its_masks_drawn_into_the_work_folder(tmp_path):
    """A depth-matched control's masks go into models/<phase>/control_masks.h5, a mask cache
    read as the detector's is; a second start draws the same ones and resumes."""
    data = tmp_path / "data"
    render(data, seed=1)
    reader = make_reader("kitti2015", data)
    write_masks(tmp_path / "masks.h5", reader)
    recipe = replace(RECIPE, masks="background-matched-pooled")
    work = tmp_path / "work"
    first = run_training_phase(reader, tmp_path / "masks.h5", TINY_MODEL, recipe, TINY_LOSS, work,
                               mask_settings=MASK_SETTINGS)
    drawn = MaskStore(work / "control_masks.h5")
    assert drawn.ids == sorted(reader.ids) and first.steps == 1
    assert (drawn.attrs["source"], drawn.attrs["seed"]) == (recipe.masks, recipe.seed)
    masks = {image_id: drawn.mask(image_id) for image_id in reader.ids}
    drawn.close()
    again = run_training_phase(reader, tmp_path / "masks.h5", TINY_MODEL, recipe, TINY_LOSS, work,
                               mask_settings=MASK_SETTINGS)
    assert again.resumed_from_epoch == 1
    redrawn = MaskStore(work / "control_masks.h5")
    assert all(np.array_equal(redrawn.mask(i), mask) for i, mask in masks.items())


def test_a_start_over_that_fails_on_an_unreadable_image_keeps_the_finished_checkpoint(phase):
    run, root = phase
    run()
    checkpoint = root / "work" / "checkpoint.pt"
    before = checkpoint.read_bytes()
    (root / "data" / "image_2" / "000000_10.png").write_bytes(b"not a png")  # a new input
    with pytest.raises(Exception, match="000000_10.png"):
        run()
    assert checkpoint.read_bytes() == before  # nothing was thrown away before the failure


def damage_entry(path, image_id: str) -> None:
    """Overwrite 32 bytes of one entry's mask data in the HDF5 file itself."""
    import h5py

    with h5py.File(path, "r") as h5file:
        mask = h5file["images"][image_id]["mask"]
        offset = mask.id.get_chunk_info(0).byte_offset if mask.chunks else mask.id.get_offset()
    with open(path, "r+b") as handle:
        handle.seek(offset)
        handle.write(b"\xff" * 32)


def test_a_damaged_mask_entry_stops_a_start_over_before_the_checkpoint_is_replaced(tmp_path):
    """32 bytes overwritten in one entry: the cache's fingerprint changes, so the phase starts
    over; every entry is read first and the damaged one named, and the finished checkpoint
    stays, whichever entry it is (also one that only a later epoch would have read)."""
    data = tmp_path / "data"
    render_dataset(data, SynthConfig(num_images=8, seed=1, height=48, width=128), progress=False)
    reader = make_reader("kitti2015", data)
    recipe = replace(RECIPE, epochs=2)  # an epoch's step reads a few of the 8 images
    for image_id in reader.ids:
        masks, work = tmp_path / "masks.h5", tmp_path / "work"
        write_masks(masks, reader)
        shutil.rmtree(work, ignore_errors=True)
        run_training_phase(reader, masks, TINY_MODEL, recipe, TINY_LOSS, work,
                           mask_settings=MASK_SETTINGS)
        before = (work / "checkpoint.pt").read_bytes()
        damage_entry(masks, image_id)
        with pytest.raises(MaskCacheError, match=f"the entry of image '{image_id}' cannot be"):
            run_training_phase(reader, masks, TINY_MODEL, recipe, TINY_LOSS, work,
                               mask_settings=MASK_SETTINGS)
        assert (work / "checkpoint.pt").read_bytes() == before, image_id


def test_another_split_of_the_same_size_starts_over_naming_it(phase, capsys):
    run, _ = phase
    run(ids=("000000_10", "000001_10"))
    capsys.readouterr()
    result = run(ids=("000002_10", "000003_10"))
    out = capsys.readouterr().out
    assert "input.image_ids" in out and "data.size" not in out
    assert result.resumed_from_epoch is None


def test_another_dataset_at_the_same_path_starts_over_naming_it(phase, capsys):
    run, root = phase
    run()
    shutil.rmtree(root / "data")
    render(root / "data", seed=2)  # same names, same size, other images
    write_masks(root / "masks.h5", make_reader("kitti2015", root / "data"))
    capsys.readouterr()
    result = run()
    out = capsys.readouterr().out
    assert "input.image_files" in out and "input.image_ids" not in out
    assert result.resumed_from_epoch is None


def test_a_cache_of_other_mask_settings_is_refused_naming_them(phase):
    run, root = phase
    with pytest.raises(MaskCacheError, match=r"score_threshold=0\.2 \(expected 0\.4\)") as caught:
        run(mask_settings={**MASK_SETTINGS, "score_threshold": 0.4})
    assert str(root / "masks.h5") in str(caught.value)
    assert not (root / "work" / "model.pt").exists()


def test_the_checkpoint_records_the_input_fingerprints(phase):
    import torch

    run, root = phase
    run()
    settings = torch.load(root / "work" / "checkpoint.pt", weights_only=True)["settings"]
    assert {"input.image_ids", "input.image_files", "input.mask_cache",
            "input.code"} <= set(settings)
    assert all(len(settings[key]) == 64 for key in ("input.image_files", "input.mask_cache"))
    assert settings["input.code"] == source_fingerprint(PROJECT / "pipeline")
    json.dumps(settings)  # plain values only


def test_a_finished_checkpoint_of_other_code_is_trained_again(phase, capsys):
    """DVC reruns a training stage when its code changed; the finished checkpoint of the old
    code must not come back as the new code's model."""
    import torch

    run, root = phase
    run()
    path = root / "work" / "checkpoint.pt"
    checkpoint = torch.load(path, weights_only=True)
    assert "input.code" in checkpoint["settings"]
    checkpoint["settings"]["input.code"] = "0" * 64  # as written by other code
    torch.save(checkpoint, path)
    capsys.readouterr()
    result = run()
    out = capsys.readouterr().out
    assert "input.code" in out and "Starting this phase over" in out
    assert result.resumed_from_epoch is None and result.steps == 1


def test_the_code_fingerprint_follows_the_python_sources(tmp_path):
    package = tmp_path / "package"
    (package / "sub").mkdir(parents=True)
    (package / "a.py").write_text("x = 1\n")
    (package / "sub" / "b.py").write_text("y = 2\n")
    first = source_fingerprint(package)
    (package / "notes.txt").write_text("not code")
    (package / "sub" / "b.cpython-311.pyc").write_bytes(b"\0")
    assert source_fingerprint(package) == first  # only .py files count
    (package / "sub" / "b.py").write_text("y = 3\n")
    assert source_fingerprint(package) != first
    (package / "sub" / "b.py").write_text("y = 2\n")
    (package / "sub" / "b.py").rename(package / "sub" / "c.py")
    assert source_fingerprint(package) != first  # a renamed module too


def test_zero_epochs_keep_the_init_weights(phase, tmp_path):
    import torch

    from pipeline.engine.training_checkpoint import save_model
    from pipeline.engine.training_config import build_model

    _, root = phase
    published = build_model(TINY_MODEL).state_dict()
    save_model(tmp_path / "published.pt", published, TINY_MODEL)
    data = make_reader("kitti2015", root / "data")
    write_masks(root / "masks.h5", data)
    result = run_training_phase(data, root / "masks.h5", TINY_MODEL, replace(RECIPE, epochs=0),
                                TINY_LOSS, root / "kept", init_weights=tmp_path / "published.pt",
                                mask_settings=MASK_SETTINGS)
    kept = torch.load(result.model_path, weights_only=True)["state_dict"]
    assert all(torch.equal(kept[key], value) for key, value in published.items())
    assert result.steps == 0 and result.final_loss is None
