"""The rig folder (your own driving data): reader, errors, `lrstereo stats` and `evaluate` on it.

One synthetic set is rendered in KITTI 2015's layout and copied into the rig layout (left/,
right/, calibration.json from its calib file) with sparse ground truth: 5 % of the pixels kept,
as LiDAR points projected into the image would be. A KITTI copy with the same sparse disparity
(`kitti_sparse`) and the synthetic obj_map gives the figures the rig folder must reproduce, with
fg/bg from a mask cache made of the same obj_map.
"""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from stage_scripts import load_stage

from pipeline.cli import main as lrstereo
from pipeline.datasets import RigFolderReader, foreground_of, make_reader
from pipeline.datasets.synthetic import SynthConfig, render_dataset
from pipeline.io import (
    CALIB_KEYS,
    DataFormatError,
    read_calib_matrices,
    read_disparity_png,
    read_image,
    read_label_png,
    write_disparity_png,
    write_image,
    write_label_png,
    write_pfm,
)
from pipeline.masks.store import (
    MaskCacheError,
    MaskEntry,
    MaskStore,
    cache_attrs,
    foreground_masks,
    write_mask_store,
)
from pipeline.pixel_statistics import pixel_statistics
from pipeline.prediction_scoring import evaluate_prediction_folder

LRSTEREO = Path(sys.executable).parent / "lrstereo"
PROJECT = Path(__file__).resolve().parents[1]
KEPT_SHARE = 0.05  # of the pixels with ground truth: LiDAR-like density


def write_masks(path, masks_by_id: dict) -> Path:
    """A mask cache (the masks stage's HDF5 format) holding these union masks, no instances."""
    entries = {image_id: MaskEntry(mask=mask, boxes=np.zeros((0, 4)), scores=[], labels=[])
               for image_id, mask in masks_by_id.items()}
    attrs = cache_attrs(arch="resnet18_fpn_light", weights_fingerprint="obj_map",
                        score_threshold=0.5, mask_threshold=0.5, classes=["car"],
                        label_space="vehicles")
    return write_mask_store(path, entries, attrs)


def copy_to_rig(kitti_root: Path, rig_root: Path, sparse: dict) -> Path:
    """The rig layout of a KITTI 2015 set: its images, its calibration as K and baseline, and
    the given sparse disparity maps."""
    for kitti_dir, rig_dir in (("image_2", "left"), ("image_3", "right")):
        shutil.copytree(kitti_root / kitti_dir, rig_root / rig_dir)
    kitti = make_reader("kitti2015", kitti_root)  # one rig: every frame has this calibration
    calib_file = kitti.calib_path(kitti.ids[0])
    projection = read_calib_matrices(calib_file)[CALIB_KEYS["kitti2015"][0]].reshape(3, 4)
    (rig_root / "calibration.json").write_text(json.dumps(
        {"K": projection[:, :3].tolist(), "baseline": kitti[0].baseline}))
    for image_id, disparity in sparse.items():
        write_disparity_png(rig_root / "disparity" / f"{image_id}.png", disparity)
    return rig_root


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    """Paths: the dense original, its sparse KITTI copy, the rig folder, predictions, masks."""
    base = tmp_path_factory.mktemp("rig")
    original = base / "synth"
    render_dataset(original, SynthConfig(num_images=3, seed=1, height=48, width=128, focal=150.0,
                                         baseline=2.6), progress=False)
    rng = np.random.default_rng(0)
    ids = sorted(path.stem for path in (original / "image_2").glob("*.png"))
    kept, sparse, obj_masks = {}, {}, {}
    kitti_sparse = base / "kitti_sparse"
    shutil.copytree(original, kitti_sparse)
    for image_id in ids:
        dense = read_disparity_png(original / "disp_occ_0" / f"{image_id}.png")
        kept[image_id] = (rng.random(dense.shape) < KEPT_SHARE) & (dense > 0)
        sparse[image_id] = np.where(kept[image_id], dense, 0.0)
        write_disparity_png(kitti_sparse / "disp_occ_0" / f"{image_id}.png", sparse[image_id])
        obj_masks[image_id] = read_label_png(original / "obj_map" / f"{image_id}.png") > 0
        # a prediction with errors of all sizes: the dense truth, scaled by 0.7 to 1.3
        prediction = dense * rng.uniform(0.7, 1.3, dense.shape) + (dense <= 0)
        write_disparity_png(base / "pred" / f"{image_id}.png", prediction)
    rig = copy_to_rig(original, base / "rig", sparse)
    masks = write_masks(base / "masks.h5", obj_masks)
    return {"original": original, "kitti_sparse": kitti_sparse, "rig": rig, "pred": base / "pred",
            "masks": masks, "ids": ids, "kept": kept, "obj_masks": obj_masks}


def rig_copy(sets, tmp_path, without=()) -> Path:
    """A copy of the rig folder to break, leaving out the named entries."""
    root = tmp_path / "rig"
    shutil.copytree(sets["rig"], root, ignore=lambda folder, names: [
        name for name in names if Path(folder) == sets["rig"] and name in without])
    return root


# --- the reader -----------------------------------------------------------------------------

def test_reader_gives_the_kitti_readers_samples_valid_where_kept(sets):
    rig = make_reader("rig", sets["rig"])
    kitti = make_reader("kitti2015", sets["original"])
    assert isinstance(rig, RigFolderReader) and rig.ids == kitti.ids == sets["ids"]
    for ours, theirs in zip(rig, kitti):
        kept = sets["kept"][ours.image_id]
        np.testing.assert_array_equal(ours.left, theirs.left)
        np.testing.assert_array_equal(ours.right, theirs.right)
        assert (ours.focal, ours.baseline) == (theirs.focal, theirs.baseline)
        np.testing.assert_array_equal(ours.valid, kept)
        np.testing.assert_array_equal(ours.disparity[kept], theirs.disparity[kept])
        assert not ours.disparity[~kept].any()
        assert 0 < kept.sum() < 0.1 * kept.size
        assert ours.foreground is None and ours.metric_depth
        assert all(path.is_file() for path in rig.files(ours.image_id))


def test_split_file_foreground_folder_jpg_images_and_pfm_disparity(sets, tmp_path):
    root = rig_copy(sets, tmp_path)
    first, second = sets["ids"][:2]
    for image_id, mask in sets["obj_masks"].items():
        write_label_png(root / "foreground" / f"{image_id}.png", mask.astype(np.uint8) * 255)
    for folder in ("left", "right"):  # a JPEG pair: the same file name on both sides
        image = read_image(root / folder / f"{first}.png")
        (root / folder / f"{first}.png").unlink()
        cv2.imwrite(str(root / folder / f"{first}.jpg"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    pfm = read_disparity_png(root / "disparity" / f"{second}.png")
    (root / "disparity" / f"{second}.png").unlink()
    write_pfm(root / "disparity" / f"{second}.pfm", np.where(pfm > 0, pfm, np.inf))
    split = tmp_path / "val.txt"
    split.write_text(f"{second}\n{first}\n")

    reader = make_reader("rig", root, split_file=split)
    assert reader.ids == [second, first]
    pfm_sample, jpg_sample = reader
    np.testing.assert_array_equal(pfm_sample.valid, sets["kept"][second])  # inf: no truth
    np.testing.assert_array_equal(pfm_sample.disparity[pfm_sample.valid], pfm[pfm > 0])
    np.testing.assert_array_equal(jpg_sample.left, read_image(root / "left" / f"{first}.jpg"))
    assert reader.left_path(first).name == f"{first}.jpg"
    for sample in reader:
        np.testing.assert_array_equal(sample.foreground, sets["obj_masks"][sample.image_id])


def test_without_disparity_there_is_no_ground_truth_and_scoring_says_so(sets, tmp_path, capsys):
    root = rig_copy(sets, tmp_path, without=("disparity",))
    sample = make_reader("rig", root)[0]
    assert not sample.valid.any() and not sample.disparity.any()
    assert sample.left.shape == (48, 128, 3)  # prediction and masks still have their images

    out = tmp_path / "metrics.json"
    assert lrstereo(["evaluate", "--kind", "rig", "--gt", str(root), "--pred", str(sets["pred"]),
                     "--masks", str(sets["masks"]), "--out", str(out)]) == 1
    error = capsys.readouterr().err
    assert f"{root}: none of the 3 images has ground truth" in error and "disparity/" in error
    assert not out.exists()
    assert lrstereo(["stats", "--kind", "rig", "--root", str(root), "--masks",
                     str(sets["masks"]), "--out", str(out)]) == 1
    assert "none of the 3 images has a valid ground-truth pixel" in capsys.readouterr().err


def _write_calibration(root, calibration) -> None:
    (root / "calibration.json").write_text(calibration if isinstance(calibration, str)
                                           else json.dumps(calibration))


K = [[150.0, 0.0, 64.0], [0.0, 150.0, 4.0], [0.0, 0.0, 1.0]]


@pytest.mark.parametrize("calibration, message", [
    (None, "calibration file not found: write {\"K\""),
    ("{\"K\": [[150, 0, 64]", "not valid JSON"),
    ({"K": K}, "needs the keys 'K' and 'baseline' (have: ['K'])"),
    ({"K": [row + [0.0] for row in K], "baseline": 0.5}, "'K' must be a 3x3 matrix"),
    ({"K": [[150, 0, 64], [0, 150, 4]], "baseline": 0.5}, "'K' must be a 3x3 matrix"),
    ({"K": [["150", 0, 64], [0, 150, 4], [0, 0, 1]], "baseline": 0.5}, "3x3 matrix of numbers"),
    ('{"K": [[NaN, 0, 64], [0, 150, 4], [0, 0, 1]], "baseline": 0.5}', "not finite"),
    ({"K": [[-150, 0, 64], [0, 150, 4], [0, 0, 1]], "baseline": 0.5}, "fx, the focal length"),
    ({"K": K, "baseline": -0.54}, "'baseline' is -0.54, expected a finite number > 0"),
    ({"K": K, "baseline": "0.54"}, "in metres"),
    ({"K": K, "baseline": True}, "'baseline' is true"),
])
def test_calibration_errors_name_the_file_and_the_fix(sets, tmp_path, calibration, message):
    root = rig_copy(sets, tmp_path, without=("calibration.json",))
    if calibration is not None:
        _write_calibration(root, calibration)
    with pytest.raises(DataFormatError, match="calibration.json") as error:
        make_reader("rig", root)
    assert error.value.path == root / "calibration.json"
    assert message in str(error.value)


def test_missing_and_mismatched_files_are_named(sets, tmp_path):
    root = rig_copy(sets, tmp_path)
    first, second = sets["ids"][:2]
    (root / "right" / f"{second}.png").unlink()
    with pytest.raises(DataFormatError, match="right image") as error:
        make_reader("rig", root)
    assert error.value.path == root / "right" / f"{second}.png"

    shutil.copy(root / "right" / f"{first}.png", root / "right" / f"{second}.png")
    (root / "disparity" / f"{first}.png").unlink()
    with pytest.raises(DataFormatError, match="disparity map .*all-zero PNG") as error:
        make_reader("rig", root)
    assert error.value.path == root / "disparity" / f"{first}.png"

    write_disparity_png(root / "disparity" / f"{first}.png", np.ones((48, 100)))
    with pytest.raises(DataFormatError, match="size 48x100 differs from 48x128") as error:
        make_reader("rig", root).load(first)
    assert error.value.path == root / "disparity" / f"{first}.png"

    write_image(root / "left" / f"{first}.jpg", np.zeros((48, 128, 3), np.uint8))
    with pytest.raises(DataFormatError, match="would both be image"):
        make_reader("rig", root)

    with pytest.raises(DataFormatError, match="rig folder .*calibration.json"):
        make_reader("rig", tmp_path / "nowhere")
    with pytest.raises(ValueError, match=r"rig reader has no option\(s\) \['occluded'\]"):
        make_reader("rig", sets["rig"], occluded=False)


# --- stats and evaluate with fg/bg from masks -------------------------------------------------

def test_stats_and_evaluate_of_the_console_script_with_masks_match_kitti_with_obj_map(
        sets, tmp_path):
    kitti_sparse = make_reader("kitti2015", sets["kitti_sparse"])
    stats_out, metrics_out = tmp_path / "stats.json", tmp_path / "metrics.json"
    shown = subprocess.run(
        [str(LRSTEREO), "stats", "--kind", "rig", "--root", str(sets["rig"]), "--masks",
         str(sets["masks"]), "--out", str(stats_out)], capture_output=True, text=True, check=True)
    assert f"foreground (fg/bg): the masks of {sets['masks']}" in shown.stdout
    stats = json.loads(stats_out.read_text())
    assert stats == json.loads(json.dumps(pixel_statistics(kitti_sparse)))
    assert stats["counts"]["fg_near"] > 0 and stats["valid_pixels"] == sum(
        int(kept.sum()) for kept in sets["kept"].values())

    shown = subprocess.run(
        [str(LRSTEREO), "evaluate", "--kind", "rig", "--gt", str(sets["rig"]), "--pred",
         str(sets["pred"]), "--masks", str(sets["masks"]), "--out", str(metrics_out)],
        capture_output=True, text=True, check=True)
    assert f"foreground (fg/bg): the masks of {sets['masks']}" in shown.stdout
    metrics = json.loads(metrics_out.read_text())
    expected = evaluate_prediction_folder(sets["pred"], kitti_sparse, progress=False)
    assert metrics == json.loads(json.dumps(expected))
    assert metrics["pixels"]["fg"] > 0 and metrics["d1"]["fg"] is not None


def test_without_masks_fg_bg_are_absent_and_all_pixels_unchanged(sets, tmp_path, capsys):
    out = tmp_path / "metrics.json"
    assert lrstereo(["evaluate", "--kind", "rig", "--gt", str(sets["rig"]), "--pred",
                     str(sets["pred"]), "--out", str(out)]) == 0
    assert "foreground (fg/bg): none" in capsys.readouterr().out
    metrics = json.loads(out.read_text())
    expected = evaluate_prediction_folder(sets["pred"], make_reader("kitti2015",
                                                                    sets["kitti_sparse"]),
                                          progress=False)
    assert metrics["pixels"] == {"all": expected["pixels"]["all"], "fg": 0, "bg": 0}
    assert metrics["d1"]["all"] == expected["d1"]["all"] and metrics["d1"]["fg"] is None
    assert lrstereo(["stats", "--kind", "rig", "--root", str(sets["rig"]), "--out",
                     str(out)]) == 1
    assert "--masks masks.h5" in capsys.readouterr().err


def test_the_datasets_own_foreground_wins_over_the_masks(sets, tmp_path, capsys):
    root = rig_copy(sets, tmp_path)
    for image_id, mask in sets["obj_masks"].items():
        write_label_png(root / "foreground" / f"{image_id}.png", mask.astype(np.uint8))
    inverted = {image_id: ~mask for image_id, mask in sets["obj_masks"].items()}
    wrong = MaskStore(write_masks(tmp_path / "wrong.h5", inverted))
    reader = make_reader("rig", root)
    kitti_sparse = make_reader("kitti2015", sets["kitti_sparse"])

    sample = reader[0]
    np.testing.assert_array_equal(foreground_of(sample, wrong), sets["obj_masks"][sample.image_id])
    assert (evaluate_prediction_folder(sets["pred"], reader, progress=False, masks=wrong)
            == evaluate_prediction_folder(sets["pred"], kitti_sparse, progress=False))
    assert pixel_statistics(reader, masks=wrong) == pixel_statistics(kitti_sparse)
    # and on the KITTI layout: obj_map wins over the cache, which is not even opened for it
    out = tmp_path / "metrics.json"
    assert lrstereo(["evaluate", "--gt", str(sets["kitti_sparse"]), "--pred", str(sets["pred"]),
                     "--masks", str(tmp_path / "absent.h5"), "--out", str(out)]) == 0
    assert "the dataset's own annotation" in capsys.readouterr().out
    assert json.loads(out.read_text())["d1"] == json.loads(json.dumps(
        evaluate_prediction_folder(sets["pred"], kitti_sparse, progress=False)))["d1"]


def test_a_mask_cache_that_does_not_fit_the_images_is_refused(sets, tmp_path, capsys):
    first = sets["ids"][0]
    partial = write_masks(tmp_path / "partial.h5", {first: sets["obj_masks"][first]})
    out = tmp_path / "metrics.json"
    args = ["evaluate", "--kind", "rig", "--gt", str(sets["rig"]), "--pred", str(sets["pred"]),
            "--out", str(out)]
    assert lrstereo([*args, "--masks", str(partial)]) == 1
    assert "is incomplete: 2 image ids missing" in capsys.readouterr().err
    small = write_masks(tmp_path / "small.h5", {i: np.zeros((8, 8), bool) for i in sets["ids"]})
    assert lrstereo([*args, "--masks", str(small)]) == 1
    assert f"{small}: mask of image '{first}' is 8x8 (W x H)" in capsys.readouterr().err
    assert lrstereo([*args, "--noc"]) == 1
    assert "--noc: the rig layout has no non-occluded" in capsys.readouterr().err


def test_the_evaluate_stage_uses_the_mask_cache_only_without_an_annotation(sets, tmp_path,
                                                                           monkeypatch):
    evaluate_stage = load_stage("evaluate")

    monkeypatch.chdir(tmp_path)
    store, line = foreground_masks(evaluate_stage.MASKS, make_reader("kitti2015", sets["original"]))
    assert store is None and line.endswith("data/masks/finetune.h5 is not used")
    with pytest.raises(MaskCacheError, match="data/masks/finetune.h5 not found"):
        foreground_masks(evaluate_stage.MASKS, make_reader("rig", sets["rig"]))
    (tmp_path / "data" / "masks").mkdir(parents=True)
    shutil.copy(sets["masks"], tmp_path / "data" / "masks" / "finetune.h5")
    store, line = foreground_masks(evaluate_stage.MASKS, make_reader("rig", sets["rig"]))
    assert store.ids == sets["ids"]
    assert line.startswith("foreground (fg/bg): the masks of data/masks/finetune.h5")


def test_params_point_the_pipeline_at_a_rig_folder(sets, tmp_path, monkeypatch):
    # the data.finetune entry of the README's "Your own driving data", as the stages read it
    from stage_params import dataset_reader

    train, val = tmp_path / "train.txt", tmp_path / "val.txt"
    train.write_text("\n".join(sets["ids"][:2]) + "\n")
    val.write_text(f"{sets['ids'][2]}\n")
    data = {"finetune": {"kind": "rig", "root": str(sets["rig"]), "train_split": str(train),
                         "val_split": str(val), "options": {}}}
    assert dataset_reader(data, "finetune", "train_split").ids == sets["ids"][:2]
    reader = dataset_reader(data, "finetune", "val_split")
    assert isinstance(reader, RigFolderReader) and reader.ids == [sets["ids"][2]]
    assert dataset_reader(data, "finetune").ids == sets["ids"]  # the masks stage: every image
