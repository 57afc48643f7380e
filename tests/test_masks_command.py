"""`lrstereo masks`: a plain folder of images into the masks stage's HDF5 cache, with the
stage's code; the errors a user can fix are one line and exit 1.

A tiny light detector, trained for 2 steps on 3 rendered 64 x 160 images, stands in for real
weights; score threshold 0 so that its (poor) detections are kept and written.
"""

from __future__ import annotations

import hashlib
import shutil

import numpy as np
import pytest
import torch
from output_failure_helpers import DISKS, one_error_line, run_lrstereo_on

from pipeline.classes import VEHICLE_CLASSES
from pipeline.cli import main
from pipeline.commands.masks import image_paths_in
from pipeline.datasets import make_reader
from pipeline.datasets.synthetic import SynthConfig, render_dataset
from pipeline.io import write_image
from pipeline.masks.detector import build_detector, coco_weights_path, load_detector
from pipeline.masks.detector_training import DetectorTrainConfig, train_detector
from pipeline.masks.label_spaces import COCO_NUM_CLASSES
from pipeline.masks.mask_cache_writer import write_mask_cache
from pipeline.masks.store import MaskStore, cache_attrs

HEIGHT, WIDTH = 64, 160
IDS = ["000000_10", "000001_10", "000002_10"]
# The stage-equality test compares bytes, which holds on one device with one batch size.
RUN = ["--score-threshold", "0", "--batch-size", "2", "--device", "cpu", "--quiet"]


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """(KITTI-layout root, plain folder holding copies of its left images, detector file)."""
    base = tmp_path_factory.mktemp("masks_command")
    root = base / "synthetic"
    render_dataset(root, SynthConfig(num_images=len(IDS), seed=3, height=HEIGHT, width=WIDTH),
                   progress=False)
    images = base / "images"
    images.mkdir()
    for path in sorted((root / "image_2").glob("*.png")):
        shutil.copy(path, images / path.name)
    detector = base / "detector.pt"
    config = DetectorTrainConfig(steps=2, batch_size=2, warmup_steps=1, seed=0)
    train_detector(root, IDS, config, out_path=detector, progress=False)
    return root, images, detector


def test_folder_masks_are_the_masks_stage_cache(rendered, tmp_path):
    root, images, detector = rendered
    out = tmp_path / "masks.h5"
    assert main(["masks", "--images", str(images), "--out", str(out),
                 "--weights", str(detector), *RUN]) == 0

    attrs = cache_attrs("resnet18_fpn_light", hashlib.sha256(detector.read_bytes()).hexdigest(),
                        0.0, 0.5, VEHICLE_CLASSES, "vehicles")
    with MaskStore(out) as store:
        store.check(attrs, ids=IDS)
        assert store.ids == IDS
        assert store.attrs["foreground_labels"] == [1, 2, 3, 4, 5, 6]
        assert store.attrs["image_count"] == len(IDS)
        for image_id in IDS:
            assert store.mask(image_id).shape == (HEIGHT, WIDTH)
            instances = store.instances(image_id)
            assert instances["boxes"].shape == (len(instances["labels"]), 4)
            assert set(instances["labels"]) <= set(range(1, len(VEHICLE_CLASSES) + 1))
        assert sum(len(store.instances(image_id)["labels"]) for image_id in IDS) > 0

    # The stage's call on the dataset the images came from writes the same bytes.
    stage_detector = load_detector(detector, min_size=HEIGHT, max_size=WIDTH,
                                   box_score_thresh=0.0)
    stage_out = write_mask_cache(stage_detector, make_reader("kitti2015", root),
                                 tmp_path / "stage.h5", attrs, batch_size=2, score_threshold=0.0,
                                 mask_threshold=0.5, foreground_labels=range(1, 7),
                                 progress=False, precision="auto")  # params.yaml's, the CLI's
    assert stage_out.read_bytes() == out.read_bytes()


def test_torchvision_state_dict_and_class_subset(rendered, tmp_path):
    _, images, detector = rendered
    state_dict = tmp_path / "maskrcnn_state.pth"
    torch.save(torch.load(detector, weights_only=True)["state_dict"], state_dict)
    out = tmp_path / "cars.h5"
    assert main(["masks", "--images", str(images), "--out", str(out), "--weights",
                 str(state_dict), "--arch", "resnet18_fpn_light", "--classes", "car,van",
                 *RUN]) == 0
    with MaskStore(out) as store:
        assert store.attrs["classes"] == ["car", "van"]
        assert store.attrs["label_space"] == "vehicles"
        assert store.attrs["foreground_labels"] == [1, 3]  # VEHICLE_CLASSES order, 1-based
        for image_id in IDS:
            assert set(store.instances(image_id)["labels"]) <= {1, 3}


def test_coco_weights_from_the_checkpoint_cache(rendered, tmp_path, monkeypatch, capsys):
    _, images, _ = rendered
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    coco_file = coco_weights_path("resnet50_fpn")
    assert coco_file.parent == tmp_path / "torch" / "hub" / "checkpoints"
    coco_file.parent.mkdir(parents=True)
    torch.manual_seed(0)  # random weights in the COCO file's place: same keys and shapes
    torch.save(build_detector("resnet50_fpn", COCO_NUM_CLASSES).state_dict(), coco_file)
    one_image = tmp_path / "one"
    one_image.mkdir()
    shutil.copy(images / f"{IDS[0]}.png", one_image)

    out = tmp_path / "coco.h5"
    assert main(["masks", "--images", str(one_image), "--out", str(out), "--weights", "coco",
                 "--classes", "car,van", *RUN]) == 0
    assert "no class for van" in capsys.readouterr().err
    with MaskStore(out) as store:
        assert store.ids == [IDS[0]]
        assert store.attrs["arch"] == "resnet50_fpn" and store.attrs["label_space"] == "coco"
        assert store.attrs["foreground_labels"] == [3]  # COCO's car; COCO has no van
        assert store.attrs["weights_fingerprint"] == hashlib.sha256(
            coco_file.read_bytes()).hexdigest()
        assert store.mask(IDS[0]).shape == (HEIGHT, WIDTH)


def test_folder_listing_takes_png_and_jpg_by_stem(tmp_path):
    image = np.zeros((8, 8, 3), dtype=np.uint8)
    write_image(tmp_path / "b.png", image)
    write_image(tmp_path / "a.JPG", image)
    (tmp_path / "notes.txt").write_text("not an image")
    (tmp_path / "sub").mkdir()
    write_image(tmp_path / "sub" / "c.png", image)
    assert {image_id: path.name for image_id, path in image_paths_in(tmp_path).items()} == {
        "a": "a.JPG", "b": "b.png"}
    write_image(tmp_path / "b.jpeg", image)
    with pytest.raises(ValueError, match="b.jpeg and b.png|b.png and b.jpeg"):
        image_paths_in(tmp_path)


def run_failing(argv, capsys) -> str:
    """stderr of an `lrstereo` run that must exit 1 with one line."""
    assert main(argv) == 1
    message = capsys.readouterr().err.strip()
    assert "\n" not in message and message.startswith("lrstereo masks: error: ")
    return message


def test_coco_weights_missing_from_the_cache_are_named(rendered, tmp_path, monkeypatch, capsys):
    _, images, _ = rendered
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    message = run_failing(["masks", "--images", str(images), "--out", str(tmp_path / "m.h5"),
                           "--weights", "coco"], capsys)
    assert "maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth" in message
    assert str(tmp_path / "torch" / "hub" / "checkpoints") in message
    assert not (tmp_path / "m.h5").exists()


def test_empty_or_missing_folder_is_named(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "readme.txt").write_text("no images here")
    for folder, problem in ((empty, "no .png, .jpg or .jpeg images"),
                            (tmp_path / "absent", "no such folder")):
        message = run_failing(["masks", "--images", str(folder), "--out",
                               str(tmp_path / "m.h5"), "--weights", "coco"], capsys)
        assert str(folder) in message and problem in message


@pytest.mark.parametrize("extra, expected", [
    (["--classes", "car,train"], "unknown class train; choose from car,truck,van,bus"),
    (["--arch", "resnet50_fpn"], "is a resnet18_fpn_light detector, not --arch resnet50_fpn"),
    (["--score-threshold", "1.5"], "--score-threshold must lie in [0, 1]"),
])
def test_unusable_arguments_are_one_line(rendered, tmp_path, capsys, extra, expected):
    _, images, detector = rendered
    message = run_failing(["masks", "--images", str(images), "--out", str(tmp_path / "m.h5"),
                           "--weights", str(detector), *extra], capsys)
    assert expected in message


def test_weights_of_another_arch_are_one_line(rendered, tmp_path, capsys):
    _, images, detector = rendered
    state_dict = tmp_path / "light_state.pth"
    torch.save(torch.load(detector, weights_only=True)["state_dict"], state_dict)
    message = run_failing(["masks", "--images", str(images), "--out", str(tmp_path / "m.h5"),
                           "--weights", str(state_dict), "--arch", "resnet50_fpn"], capsys)
    assert str(state_dict) in message and "--arch must name the architecture" in message


def test_a_file_that_is_no_detector_is_named(rendered, tmp_path, capsys):
    _, images, _ = rendered
    not_a_detector = tmp_path / "psmnet.pth"
    torch.save({"dres0.0.0.weight": torch.zeros(1)}, not_a_detector)
    message = run_failing(["masks", "--images", str(images), "--out", str(tmp_path / "m.h5"),
                           "--weights", str(not_a_detector)], capsys)
    assert str(not_a_detector) in message and "Mask R-CNN state_dict" in message


# --- an existing --out: only the same cache is replaced without --overwrite -----------------

def test_an_out_that_is_not_a_mask_cache_is_refused_unless_overwrite(rendered, tmp_path, capsys):
    _, images, detector = rendered
    notes = tmp_path / "notes.h5"
    notes.write_text("my notes, not a mask cache")
    argv = ["masks", "--images", str(images), "--out", str(notes), "--weights", str(detector),
            *RUN]
    message = run_failing(argv, capsys)
    assert f"--out {notes}: it exists and is not a mask cache" in message
    assert "--overwrite" in message
    assert notes.read_text() == "my notes, not a mask cache"
    assert sorted(path.name for path in tmp_path.iterdir()) == ["notes.h5"]  # no partial file
    assert main([*argv, "--overwrite"]) == 0
    with MaskStore(notes) as store:
        assert store.ids == IDS


def test_a_cache_of_the_same_settings_is_made_again_if_no_image_of_it_is_lost(rendered, tmp_path,
                                                                              capsys):
    _, images, detector = rendered
    out = tmp_path / "masks.h5"
    argv = ["masks", "--images", str(images), "--out", str(out), "--weights", str(detector), *RUN]
    assert main(argv) == 0
    first = out.read_bytes()
    assert main(argv) == 0  # as the masks stage reruns: the same cache again
    assert out.read_bytes() == first
    # the same images with another threshold, or fewer images: another cache, refused
    message = run_failing([*argv[:-len(RUN)], "--score-threshold", "0.1", *RUN[2:]], capsys)
    assert "made with other settings (score_threshold differ)" in message
    one_image = tmp_path / "one"
    one_image.mkdir()
    shutil.copy(images / f"{IDS[0]}.png", one_image)
    message = run_failing(["masks", "--images", str(one_image), "--out", str(out), "--weights",
                           str(detector), *RUN], capsys)
    assert "a mask cache of other images too (2 not among these, first: 000001_10, 000002_10)" \
        in message
    assert out.read_bytes() == first
    # a cache of some of the images is made again with all of them: nothing of it is lost
    one_out = tmp_path / "one.h5"
    assert main(["masks", "--images", str(one_image), "--out", str(one_out), "--weights",
                 str(detector), *RUN]) == 0
    assert main(["masks", "--images", str(images), "--out", str(one_out), "--weights",
                 str(detector), *RUN]) == 0
    with MaskStore(one_out) as store:
        assert store.ids == IDS


def test_an_out_that_is_a_folder_is_one_line(rendered, tmp_path, capsys):
    _, images, detector = rendered
    (tmp_path / "masks.h5").mkdir()
    message = run_failing(["masks", "--images", str(images), "--out", str(tmp_path / "masks.h5"),
                           "--weights", str(detector), "--overwrite", *RUN], capsys)
    assert f"cannot write {tmp_path / 'masks.h5'}: it is a folder" in message


@pytest.mark.parametrize("disk", DISKS)
def test_masks_onto_a_disk_that_refuses_them_is_one_line(rendered, tmp_path, disk):
    _, images, detector = rendered
    folder = tmp_path / "out"
    folder.mkdir()
    out = folder / "masks.h5"
    result = run_lrstereo_on(disk, ["masks", "--images", str(images), "--out", str(out),
                                    "--weights", str(detector), *RUN], out)
    assert result.returncode == 1
    line = one_error_line(result.stderr, "lrstereo masks")
    assert f"cannot write {out}" in line or f"cannot write {folder}" in line, line
    assert not out.exists()
