"""Detector side of the masks: class map, offline builds and weights, annotations as targets,
and a light detector trained for a few steps and run end to end into a real HDF5 cache."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from detector_train_helper import TINY_DETECTOR
from process_helpers import kill_once_exists
from torchvision.ops.misc import FrozenBatchNorm2d

from pipeline.classes import VEHICLE_CLASSES
from pipeline.datasets import make_reader
from pipeline.datasets.synthetic import SynthConfig, render_dataset
from pipeline.masks.annotations import (
    DetectionExample,
    annotation_path,
    load_detection_example,
    read_annotation,
)
from pipeline.masks.detector import (
    MissingWeightsError,
    build_detector,
    coco_weights_path,
    load_detector,
    save_detector,
    weights_fingerprint,
)
from pipeline.masks.detector_training import (
    DetectorTrainConfig,
    ShuffledBatches,
    drop_small_instances,
    train_detector,
)
from pipeline.masks.label_spaces import (
    COCO_VEHICLE_LABELS,
    foreground_labels,
    label_names,
    vehicle_label_map,
)
from pipeline.masks.mask_cache_writer import write_mask_cache
from pipeline.masks.quality import mask_quality
from pipeline.masks.store import MaskStore, cache_attrs
from pipeline.runtime import PrecisionError

TINY = {"height": 64, "width": 160}
HELPER = Path(__file__).with_name("detector_train_helper.py")
TRAIN_IDS = ["000000_10", "000001_10", "000002_10"]


@pytest.fixture(scope="module")
def synthetic_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("synthetic")
    render_dataset(root, SynthConfig(num_images=5, seed=3, **TINY), progress=False)
    return root


# --- class map ------------------------------------------------------------------------------

def test_coco_vehicle_ids():
    assert vehicle_label_map("coco") == {2: "bicycle", 3: "car", 4: "motorcycle", 6: "bus", 8: "truck"}
    assert 7 not in COCO_VEHICLE_LABELS  # train is not one of the paper's vehicles
    assert label_names([3, 7, 8, 1], "coco") == ["car", None, "truck", None]


def test_trained_label_space_follows_vehicle_classes():
    assert vehicle_label_map("vehicles") == {i + 1: name for i, name in enumerate(VEHICLE_CLASSES)}
    assert foreground_labels(["van", "car"], "vehicles") == [1, 3]


def test_foreground_selection_by_class_names():
    assert foreground_labels(list(VEHICLE_CLASSES), "coco") == [2, 3, 4, 6, 8]
    assert foreground_labels(["car", "van"], "coco") == [3]  # COCO has no van
    with pytest.raises(ValueError, match="person"):
        foreground_labels(["car", "person"], "coco")
    with pytest.raises(ValueError, match="label space"):
        foreground_labels(["car"], "cityscapes")


# --- builds and weights ---------------------------------------------------------------------

def test_missing_coco_weights_error_names_file_and_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    with pytest.raises(MissingWeightsError) as error:
        build_detector("resnet50_fpn", 91, "coco", min_size=64, max_size=96)
    message = str(error.value)
    assert "maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth" in message
    assert str(tmp_path / "hub" / "checkpoints") in message
    with pytest.raises(MissingWeightsError, match="maskrcnn_resnet50_fpn_v2_coco-73cbd019.pth"):
        build_detector("resnet50_fpn_v2", 91, "coco")
    with pytest.raises(ValueError, match="no COCO weights"):
        build_detector("resnet18_fpn_light", 91, "coco")


def test_coco_weights_load_from_the_checkpoint_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    torch.manual_seed(0)
    source = build_detector("resnet50_fpn", 91, None, min_size=64, max_size=96)
    path = coco_weights_path("resnet50_fpn")
    path.parent.mkdir(parents=True)
    torch.save(source.state_dict(), path)  # stands in for torchvision's file, same structure

    loaded = build_detector("resnet50_fpn", 91, "coco", min_size=64, max_size=96)
    key = "roi_heads.mask_predictor.mask_fcn_logits.weight"
    torch.testing.assert_close(loaded.state_dict()[key], source.state_dict()[key])
    assert weights_fingerprint(path) == hashlib.sha256(path.read_bytes()).hexdigest()
    with pytest.raises(ValueError, match="num_classes"):
        build_detector("resnet50_fpn", 7, "coco")

    # wrapped by the detector stage (weights: coco), it rebuilds as the COCO model itself
    wrapped = save_detector(tmp_path / "model.pt", loaded, {"arch": "resnet50_fpn", "num_classes": 91,
                                                           "min_size": 64, "max_size": 96},
                            metadata={"weights": "coco"})
    rebuilt = load_detector(wrapped)
    eps = {module.eps for module in rebuilt.modules() if isinstance(module, FrozenBatchNorm2d)}
    assert eps == {0.0}
    image = [torch.rand(3, 64, 96, generator=torch.Generator().manual_seed(1))]
    with torch.no_grad():
        features = rebuilt.eval().backbone(image[0][None])
        expected = loaded.eval().backbone(image[0][None])
    torch.testing.assert_close(features["0"], expected["0"], rtol=0, atol=0)


# --- annotations ----------------------------------------------------------------------------

def test_annotations_become_detection_targets(synthetic_root):
    image_id = "000000_10"
    annotation = read_annotation(annotation_path(synthetic_root, image_id))
    example = load_detection_example(synthetic_root, image_id)
    assert example.image.shape == (TINY["height"], TINY["width"], 3)
    assert example.masks.shape[1:] == (TINY["height"], TINY["width"])
    visible = {instance["id"]: instance for instance in annotation["instances"]}
    assert len(example.labels) == len(visible) > 0
    # Boxes computed from the masks agree with the renderer's (inclusive-exclusive) boxes.
    for box, label, instance in zip(example.boxes, example.labels, visible.values()):
        np.testing.assert_array_equal(box, instance["box"])
        assert VEHICLE_CLASSES[label - 1] == instance["class"]


def test_broken_annotation_names_the_file(tmp_path):
    path = tmp_path / "annotations" / "000000_10.json"
    path.parent.mkdir()
    path.write_text(json.dumps({"instances": [{"id": 1, "class": "tram"}]}))
    with pytest.raises(ValueError, match=f"{path}.*tram"):
        read_annotation(path)


# --- a light detector, trained a few steps, end to end --------------------------------------

def test_light_detector_trains_and_writes_a_mask_cache(synthetic_root, tmp_path):
    train_ids = ["000000_10", "000001_10", "000002_10"]
    config = DetectorTrainConfig(steps=3, batch_size=2, warmup_steps=2, seed=5)
    checkpoint = tmp_path / "detector.pt"
    model = train_detector(synthetic_root, train_ids, config, out_path=checkpoint, progress=False)
    assert not model.training
    again = train_detector(synthetic_root, train_ids, config, progress=False)
    assert weights_fingerprint(again) == weights_fingerprint(model)  # seeded

    detector = load_detector(checkpoint, box_score_thresh=0.0, box_detections_per_img=10)
    assert weights_fingerprint(detector) == weights_fingerprint(model)
    assert detector.transform.min_size == (TINY["height"],)
    assert detector.transform.max_size == TINY["width"]

    reader = make_reader("kitti2015", synthetic_root, ids=["000003_10", "000004_10"])
    labels = foreground_labels(VEHICLE_CLASSES, "vehicles")
    attrs = cache_attrs("resnet18_fpn_light", weights_fingerprint(checkpoint), 0.0, 0.5,
                        VEHICLE_CLASSES, "vehicles")
    out = write_mask_cache(detector, reader, tmp_path / "masks.h5", attrs, batch_size=2,
                           score_threshold=0.0, mask_threshold=0.5, foreground_labels=labels,
                           progress=False)
    store = MaskStore(out).check(attrs, ids=reader.ids)
    assert store.mask("000003_10").shape == (TINY["height"], TINY["width"])
    assert set(store.instances("000004_10")["labels"]) <= set(labels)
    quality = mask_quality(store, reader)
    assert quality["images"] == 2 and quality["ground_truth_pixels"] > 0
    assert quality["recall"] is not None and 0.0 <= quality["recall"] <= 1.0


def test_drop_small_instances_keeps_instances_of_at_least_min_area():
    masks = np.zeros((3, 8, 8), dtype=bool)
    masks[0, :5, :4] = True  # 20 px: kept at min_area 20
    masks[1, 0, :7] = True  # 7 px: dropped
    masks[2, 2:8, 2:8] = True  # 36 px: kept
    example = DetectionExample(image_id="x", image=np.zeros((8, 8, 3), np.uint8), masks=masks,
                               boxes=np.arange(12, dtype=np.float32).reshape(3, 4),
                               labels=np.array([1, 2, 3], dtype=np.int64))
    kept = drop_small_instances(example, min_area=20)
    assert kept.labels.tolist() == [1, 3]
    assert kept.boxes.tolist() == [[0, 1, 2, 3], [8, 9, 10, 11]]
    assert kept.masks.sum(axis=(1, 2)).tolist() == [20, 36]


def test_detector_trains_and_masks_under_bf16_autocast(synthetic_root, tmp_path):
    """runtime.precision bf16 reaches the detector: training and the cache, which records it."""
    train_ids = ["000000_10", "000001_10"]
    config = DetectorTrainConfig(steps=2, batch_size=2, warmup_steps=1, seed=5)
    checkpoint = tmp_path / "detector.pt"
    fp32 = train_detector(synthetic_root, train_ids, config, progress=False)
    bf16 = train_detector(synthetic_root, train_ids, config, out_path=checkpoint,
                          progress=False, precision="bf16")
    assert weights_fingerprint(bf16) != weights_fingerprint(fp32)  # the precision acted
    assert all(torch.isfinite(p).all() for p in bf16.parameters())

    detector = load_detector(checkpoint, box_score_thresh=0.0, box_detections_per_img=10)
    reader = make_reader("kitti2015", synthetic_root, ids=["000003_10"])
    attrs = cache_attrs("resnet18_fpn_light", weights_fingerprint(checkpoint), 0.0, 0.5,
                        VEHICLE_CLASSES, "vehicles")
    out = write_mask_cache(detector, reader, tmp_path / "masks.h5", attrs, score_threshold=0.0,
                           foreground_labels=foreground_labels(VEHICLE_CLASSES, "vehicles"),
                           progress=False, precision="bf16")
    with MaskStore(out) as store:
        assert store.attrs["precision"] == "bf16"
        assert store.instances("000003_10")["scores"].dtype == np.float32


def test_fp16_on_the_cpu_is_refused_naming_the_fix(synthetic_root, tmp_path):
    config = DetectorTrainConfig(steps=1, batch_size=1, warmup_steps=1)
    with pytest.raises(PrecisionError, match="CUDA only.*use 'bf16' or 'fp32'"):
        train_detector(synthetic_root, ["000000_10"], config, progress=False, precision="fp16")


# --- resuming an interrupted detector training ------------------------------------------------

def run_helper(root, out_path, checkpoint_path) -> subprocess.Popen:
    command = [sys.executable, str(HELPER), str(root), ",".join(TRAIN_IDS), str(out_path),
               str(checkpoint_path)]
    return subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def finish(process: subprocess.Popen) -> None:
    _, stderr = process.communicate(timeout=300)
    assert process.returncode == 0, stderr.decode()


@pytest.fixture(scope="module")
def killed_run(synthetic_root, tmp_path_factory):
    """A helper run SIGKILLed once its first checkpoint exists (6 steps, one every 2): its
    work folder, and the weights of the same run never stopped (both in fresh processes)."""
    work = tmp_path_factory.mktemp("detector-runs")
    uninterrupted = run_helper(synthetic_root, work / "uninterrupted.pt", work / "u-checkpoint.pt")
    finish(uninterrupted)
    killed = run_helper(synthetic_root, work / "killed.pt", work / "checkpoint.pt")
    kill_once_exists(killed, work / "checkpoint.pt", poll_s=0.01)
    return work


def test_a_killed_detector_training_resumes_to_bitwise_the_uninterrupted_weights(
        synthetic_root, killed_run, tmp_path):
    work = tmp_path / "work"
    shutil.copytree(killed_run, work)
    step = torch.load(work / "checkpoint.pt", weights_only=True)["step"]
    assert 2 <= step < TINY_DETECTOR.steps and not (work / "killed.pt").exists()
    assert not (work / "u-checkpoint.pt").exists()  # a finished run deletes its checkpoint

    resumed = run_helper(synthetic_root, work / "killed.pt", work / "checkpoint.pt")
    _, stderr = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, stderr.decode()
    assert not (work / "checkpoint.pt").exists()
    assert (weights_fingerprint(load_detector(work / "killed.pt"))
            == weights_fingerprint(load_detector(work / "uninterrupted.pt")))


def test_a_checkpoint_of_other_settings_is_started_over_naming_them(synthetic_root, killed_run,
                                                                    tmp_path, capsys):
    checkpoint = tmp_path / "checkpoint.pt"
    shutil.copy(killed_run / "checkpoint.pt", checkpoint)
    other = replace(TINY_DETECTOR, steps=2, lr=5e-4)
    resumed = train_detector(synthetic_root, TRAIN_IDS, other, checkpoint_path=checkpoint,
                             progress=False)
    assert "other settings or inputs (detector.lr, detector.steps)" in capsys.readouterr().out
    fresh = train_detector(synthetic_root, TRAIN_IDS, other, progress=False)
    assert weights_fingerprint(resumed) == weights_fingerprint(fresh)
    assert not checkpoint.exists()


def test_other_training_images_start_over_and_a_truncated_checkpoint_too(
        synthetic_root, killed_run, tmp_path, capsys):
    checkpoint = tmp_path / "checkpoint.pt"
    shutil.copy(killed_run / "checkpoint.pt", checkpoint)
    short = replace(TINY_DETECTOR, steps=1)
    train_detector(synthetic_root, TRAIN_IDS[:2], short, checkpoint_path=checkpoint,
                   progress=False)
    assert "input.examples" in capsys.readouterr().out

    checkpoint.write_bytes((killed_run / "checkpoint.pt").read_bytes()[:1000])
    train_detector(synthetic_root, TRAIN_IDS, short, checkpoint_path=checkpoint, progress=False)
    assert "not a detector training checkpoint" in capsys.readouterr().out


def test_shuffled_batches_restored_mid_epoch_draw_what_the_original_draws():
    import random

    original = ShuffledBatches(7, 3, random.Random(0))
    drawn = [original.next() for _ in range(2)]
    copy = ShuffledBatches(7, 3, random.Random(123))
    copy.restore(original.state())
    assert [copy.next() for _ in range(5)] == [original.next() for _ in range(5)]
    assert all(len(batch) == 3 for batch in drawn)  # the 7th index waits for the next epoch
