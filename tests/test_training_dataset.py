"""The training Dataset on a tiny KITTI 2015 folder and a real HDF5 mask cache."""

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from pipeline.datasets import make_reader
from pipeline.datasets.training import StereoTrainingDataset
from pipeline.geometry import StereoCalibration
from pipeline.io import (
    CALIB_KEYS,
    write_calibration,
    write_disparity_png,
    write_image,
    write_label_png,
)
from pipeline.masks.store import MaskEntry, MaskStore, write_mask_store
from pipeline.models.inference import IMAGENET_MEAN, IMAGENET_STD, normalize_image

HEIGHT, WIDTH = 20, 30
CROP = (8, 12)
FOCAL, BASELINE = 700.0, 0.5


def _position_disparity(height, width):
    """Disparity that encodes each pixel's position: (row * width + col + 1) / 4."""
    rows, cols = np.mgrid[:height, :width]
    return ((rows * width + cols + 1) / 4.0).astype(np.float32)


def _window_of(disparity_crop, width=WIDTH):
    """(top, left) of a crop of `_position_disparity`, from its first pixel."""
    code = round(float(disparity_crop[0, 0]) * 4) - 1
    return divmod(code, width)


def write_kitti(root, sizes):
    """KITTI 2015 layout, one frame per (height, width); returns id -> (left, right, fg)."""
    truth = {}
    for frame, (height, width) in enumerate(sizes):
        image_id = f"{frame:06d}_10"
        rng = np.random.default_rng(frame)
        left = rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8)
        right = rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8)
        objects = (rng.random((height, width)) < 0.3).astype(np.uint8)
        write_image(root / "image_2" / f"{image_id}.png", left)
        write_image(root / "image_3" / f"{image_id}.png", right)
        disparity = _position_disparity(height, width)
        write_disparity_png(root / "disp_occ_0" / f"{image_id}.png", disparity)
        write_label_png(root / "obj_map" / f"{image_id}.png", objects)
        write_calibration(root / "calib_cam_to_cam" / f"{frame:06d}.txt",
                          StereoCalibration(FOCAL, BASELINE), *CALIB_KEYS["kitti2015"], cx=1, cy=1)
        truth[image_id] = (left, right, objects > 0)
    return truth


def write_masks(path, shapes, seed=5):
    """A real mask cache: id -> random H x W mask; returns the masks."""
    rng = np.random.default_rng(seed)
    masks = {image_id: rng.random(shape) < 0.5 for image_id, shape in shapes.items()}
    entries = {image_id: MaskEntry(mask, np.zeros((0, 4)), np.zeros(0), np.zeros(0))
               for image_id, mask in masks.items()}
    write_mask_store(path, entries, {"arch": "test"})
    return masks


@pytest.fixture
def kitti(tmp_path):
    truth = write_kitti(tmp_path / "training", [(HEIGHT, WIDTH)] * 3)
    return make_reader("kitti2015", tmp_path / "training"), truth


def _crop(array, top, left, size=CROP):
    return array[..., top:top + size[0], left:left + size[1]]


def test_items_have_the_documented_shapes_and_dtypes(kitti):
    reader, truth = kitti
    item = StereoTrainingDataset(reader, crop_size=CROP)[1]
    assert set(item) == {"left", "right", "disparity", "valid", "foreground", "focal_baseline",
                         "image_id"}
    for name in ("left", "right"):
        assert item[name].shape == (3, *CROP) and item[name].dtype == torch.float32
    assert item["disparity"].shape == CROP and item["disparity"].dtype == torch.float32
    for name in ("valid", "foreground"):
        assert item[name].shape == CROP and item[name].dtype == torch.bool
    assert item["focal_baseline"].shape == () and item["focal_baseline"].dtype == torch.float32
    assert float(item["focal_baseline"]) == pytest.approx(FOCAL * BASELINE)
    assert item["image_id"] == "000001_10"
    assert not item["foreground"].any()  # no mask cache given: all background

    # The crop is a window of the ImageNet-normalised images.
    top, left = _window_of(item["disparity"])
    image, right_image, _ = truth["000001_10"]
    mean = torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(3, 1, 1)
    expected = (torch.from_numpy(image).permute(2, 0, 1).float() / 255 - mean) / std
    torch.testing.assert_close(item["left"], _crop(expected, top, left))
    torch.testing.assert_close(item["right"], _crop(normalize_image(right_image), top, left))
    assert item["valid"].all()


def test_crops_are_determined_by_seed_epoch_and_index(kitti):
    reader, _ = kitti

    def windows(seed, epoch):
        dataset = StereoTrainingDataset(reader, crop_size=CROP, seed=seed)
        dataset.set_epoch(epoch)
        return [_window_of(dataset[index]["disparity"]) for index in range(len(dataset))]

    assert windows(0, 0) == windows(0, 0)  # a fresh dataset (a resumed run) gives the same
    assert windows(0, 3) == windows(0, 3)
    # 13 x 19 possible windows per image: other epochs / seeds move at least one crop.
    assert windows(0, 0) != windows(0, 1)
    assert windows(0, 0) != windows(1, 0)
    all_windows = {w for epoch in range(6) for w in windows(0, epoch)}
    assert len(all_windows) > 5
    assert all(0 <= top <= HEIGHT - CROP[0] and 0 <= left <= WIDTH - CROP[1]
               for top, left in all_windows)


def test_mask_from_the_cache_is_cropped_with_the_images(kitti, tmp_path):
    reader, truth = kitti
    masks = write_masks(tmp_path / "masks.h5", {i: (HEIGHT, WIDTH) for i in reader.ids})
    dataset = StereoTrainingDataset(reader, crop_size=CROP, masks=MaskStore(tmp_path / "masks.h5"))
    for epoch in range(3):
        dataset.set_epoch(epoch)
        for index, image_id in enumerate(reader.ids):
            item = dataset[index]
            top, left = _window_of(item["disparity"])
            expected_mask = _crop(masks[image_id], top, left)
            np.testing.assert_array_equal(item["foreground"].numpy(), expected_mask)
            np.testing.assert_array_equal(
                item["left"].numpy(), _crop(normalize_image(truth[image_id][0]), top, left).numpy()
            )


def test_vertical_flip_moves_everything_together(kitti, tmp_path):
    reader, _ = kitti
    masks = write_masks(tmp_path / "masks.h5", {i: (HEIGHT, WIDTH) for i in reader.ids})
    store = MaskStore(tmp_path / "masks.h5")
    plain = StereoTrainingDataset(reader, crop_size=CROP, masks=store, seed=2)
    flipping = StereoTrainingDataset(reader, crop_size=CROP, masks=store, seed=2,
                                     vertical_flip=True)
    flipped_count = 0
    for epoch in range(8):
        plain.set_epoch(epoch)
        flipping.set_epoch(epoch)
        for index, image_id in enumerate(reader.ids):
            reference, item = plain[index], flipping[index]
            # The flip draw comes after the crop draw: the window is the same either way.
            flipped = not torch.equal(item["disparity"], reference["disparity"])
            if flipped:
                flipped_count += 1
                for name in ("left", "right", "disparity", "valid", "foreground"):
                    torch.testing.assert_close(item[name], torch.flip(reference[name], dims=(-2,)))
                top, left = _window_of(reference["disparity"])
                np.testing.assert_array_equal(
                    item["foreground"].numpy(), _crop(masks[image_id], top, left)[::-1]
                )
    assert 0 < flipped_count < 24


def test_images_smaller_than_the_crop_are_padded_with_invalid_pixels(tmp_path):
    write_kitti(tmp_path, [(6, 10)])
    reader = make_reader("kitti2015", tmp_path)
    full_left = normalize_image(reader[0].left)
    for crop in [(8, 16), (4, 16), (8, 4)]:
        item = StereoTrainingDataset(reader, crop_size=crop, use_dataset_foreground=True)[0]
        assert item["left"].shape == (3, *crop) and item["valid"].shape == crop
        rows, cols = min(crop[0], 6), min(crop[1], 10)
        top, left = _window_of(item["disparity"], width=10)
        # Only the image's side that is shorter than the crop is padded: offset 0 there.
        assert (crop[0] <= 6 or top == 0) and (crop[1] <= 10 or left == 0)
        inside = torch.zeros(crop, dtype=torch.bool)
        inside[:rows, :cols] = True
        assert torch.equal(item["valid"], inside)
        assert torch.all(item["disparity"][~inside] == 0)
        assert not item["foreground"][~inside].any()
        assert torch.all(item["left"][:, ~inside] == 0)
        torch.testing.assert_close(item["left"][:, :rows, :cols],
                                   full_left[:, top:top + rows, left:left + cols])


def test_eval_mode_returns_the_full_image(kitti):
    reader, truth = kitti
    dataset = StereoTrainingDataset(reader, crop_size=CROP, train=False,
                                    use_dataset_foreground=True)
    item = dataset[2]
    assert item["left"].shape == (3, HEIGHT, WIDTH) and item["disparity"].shape == (HEIGHT, WIDTH)
    torch.testing.assert_close(item["left"], normalize_image(truth["000002_10"][0]))
    np.testing.assert_array_equal(item["disparity"].numpy(), _position_disparity(HEIGHT, WIDTH))
    np.testing.assert_array_equal(item["foreground"].numpy(), truth["000002_10"][2])
    dataset.set_epoch(5)
    assert torch.equal(dataset[2]["left"], item["left"])


def test_dataset_foreground_on_request(kitti):
    reader, truth = kitti
    item = StereoTrainingDataset(reader, crop_size=CROP, use_dataset_foreground=True)[0]
    top, left = _window_of(item["disparity"])
    expected = _crop(truth["000000_10"][2], top, left)
    np.testing.assert_array_equal(item["foreground"].numpy(), expected)


def test_dataset_foreground_missing_is_an_error(tmp_path):
    write_kitti(tmp_path, [(HEIGHT, WIDTH)])
    for child in (tmp_path / "obj_map").iterdir():
        child.unlink()
    (tmp_path / "obj_map").rmdir()
    dataset = StereoTrainingDataset(make_reader("kitti2015", tmp_path), crop_size=CROP,
                                    use_dataset_foreground=True)
    with pytest.raises(ValueError, match="000000_10.*no dataset foreground"):
        dataset[0]


def test_wrong_shaped_mask_names_the_image(kitti, tmp_path):
    reader, _ = kitti
    shapes = {image_id: (HEIGHT, WIDTH) for image_id in reader.ids}
    shapes["000001_10"] = (HEIGHT, WIDTH - 1)
    write_masks(tmp_path / "masks.h5", shapes)
    dataset = StereoTrainingDataset(reader, crop_size=CROP, masks=MaskStore(tmp_path / "masks.h5"))
    dataset[0]
    with pytest.raises(ValueError, match=r"'000001_10'.*\(20, 29\)"):
        dataset[1]


def test_bad_crop_size():
    with pytest.raises(ValueError, match="crop_size"):
        StereoTrainingDataset([], crop_size=(0, 8))


def test_persistent_workers_see_set_epoch(kitti):
    reader, _ = kitti
    dataset = StereoTrainingDataset(reader, crop_size=CROP, seed=4)
    loader = DataLoader(dataset, batch_size=3, num_workers=2, persistent_workers=True)
    for epoch in (0, 1, 2):
        dataset.set_epoch(epoch)
        batch = next(iter(loader))
        expected = torch.stack([dataset[index]["disparity"] for index in range(3)])
        assert torch.equal(batch["disparity"], expected)
        assert batch["image_id"] == reader.ids
