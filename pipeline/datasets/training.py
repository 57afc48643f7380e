"""The torch `Dataset` that feeds training: random crop, ImageNet normalisation, vehicle masks.

Each item is the dict of docs/ARCHITECTURE.md "Training batches":
`left`, `right` (3, h, w) float32 normalised; `disparity` (h, w) float32; `valid` (h, w) bool;
`foreground` (h, w) bool; `focal_baseline` () float32; `image_id` str.

Random choices (crop window, vertical flip) come from a generator seeded by (seed, epoch,
index), so an item is the same in any DataLoader worker and after a resumed run. Call
`set_epoch(epoch)` before iterating an epoch. Ground truth outside (0, maxdisp) is left to the
loss.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from pipeline.datasets.sample import StereoSample
from pipeline.models.inference import normalize_image


def pad_to(tensor: torch.Tensor, height: int, width: int, fill=0) -> torch.Tensor:
    """`tensor` (..., h, w) at the top-left of a (..., height, width) canvas of `fill`."""
    rows, cols = tensor.shape[-2:]
    if (rows, cols) == (height, width):
        return tensor
    out = torch.full((*tensor.shape[:-2], height, width), fill, dtype=tensor.dtype)
    out[..., :rows, :cols] = tensor
    return out


class StereoTrainingDataset(Dataset):
    """Samples of a reader as training dicts of tensors.

    crop_size: (h, w) of the random crop in training; images smaller than the crop are padded
        at the bottom/right with invalid pixels (disparity 0, valid False, image 0 = mean colour).
    masks: any object with `mask(image_id) -> H x W bool` (the HDF5 `MaskStore`); it supplies
        `foreground`, cropped and flipped with the images. None: all False, or the reader's own
        `sample.foreground` (KITTI's obj_map) when `use_dataset_foreground` is True.
    train: True = random crop (and flip); False = the full image, no randomness.
    seed: with the epoch and the index, fixes every random choice.
    vertical_flip: flip the whole pair upside down with probability 0.5 in training (a vertical
        flip keeps the rows of a rectified pair aligned, a horizontal one would not).
    """

    def __init__(self, reader, crop_size: tuple[int, int] = (256, 512), masks=None,
                 train: bool = True, seed: int = 0, vertical_flip: bool = False,
                 use_dataset_foreground: bool = False):
        crop_height, crop_width = crop_size
        if crop_height <= 0 or crop_width <= 0:
            raise ValueError(f"crop_size must be positive, got {crop_size}")
        self.reader = reader
        self.crop_size = (int(crop_height), int(crop_width))
        self.masks = masks
        self.train = train
        self.seed = int(seed)
        self.vertical_flip = vertical_flip
        self.use_dataset_foreground = use_dataset_foreground
        # In shared memory so that persistent DataLoader workers see `set_epoch` of the parent.
        self._epoch = torch.zeros((), dtype=torch.int64).share_memory_()

    @property
    def epoch(self) -> int:
        return int(self._epoch)

    def set_epoch(self, epoch: int) -> None:
        """Select the random crops of this epoch (call before iterating the DataLoader)."""
        self._epoch.fill_(int(epoch))

    def __len__(self) -> int:
        return len(self.reader)

    def rng(self, index: int) -> np.random.Generator:
        """The generator of item `index` in the current epoch."""
        return np.random.default_rng([self.seed, self.epoch, int(index)])

    def __getitem__(self, index: int) -> dict:
        sample = self.reader[index]
        foreground = self._foreground(sample)
        left, right = sample.left, sample.right
        disparity, valid = sample.disparity, sample.valid

        if self.train:
            rng = self.rng(index)
            height, width = disparity.shape
            crop_height, crop_width = self.crop_size
            # Uniform crop position; 0 where the image is smaller than the crop (then padded).
            top = int(rng.integers(0, max(height - crop_height, 0) + 1))
            left_edge = int(rng.integers(0, max(width - crop_width, 0) + 1))
            # Cut the window first (numpy views), so only the crop is normalised.
            rows = slice(top, top + crop_height)
            cols = slice(left_edge, left_edge + crop_width)
            left, right = left[rows, cols], right[rows, cols]
            disparity, valid = disparity[rows, cols], valid[rows, cols]
            foreground = foreground[rows, cols]

        item = {
            "left": normalize_image(left),
            "right": normalize_image(right),
            "disparity": torch.from_numpy(np.ascontiguousarray(disparity, dtype=np.float32)),
            "valid": torch.from_numpy(np.ascontiguousarray(valid, dtype=bool)),
            "foreground": torch.from_numpy(np.ascontiguousarray(foreground, dtype=bool)),
        }
        if self.train:
            # Images smaller than the crop: pad bottom/right; padded pixels are invalid and
            # their image values 0, the mean colour after normalisation.
            for name, fill in (("left", 0.0), ("right", 0.0), ("disparity", 0.0),
                               ("valid", False), ("foreground", False)):
                item[name] = pad_to(item[name], crop_height, crop_width, fill)
            if self.vertical_flip and rng.random() < 0.5:
                for name in ("left", "right", "disparity", "valid", "foreground"):
                    item[name] = torch.flip(item[name], dims=(-2,))

        item["focal_baseline"] = torch.tensor(sample.focal_baseline, dtype=torch.float32)
        item["image_id"] = sample.image_id
        return item

    def _foreground(self, sample: StereoSample) -> np.ndarray:
        """H x W bool: the mask cache's mask, the dataset's own, or all False."""
        image_shape = sample.disparity.shape
        if self.masks is not None:
            mask = np.asarray(self.masks.mask(sample.image_id))
            if mask.shape != image_shape:
                raise ValueError(
                    f"mask of image {sample.image_id!r} has shape {mask.shape}, the image is "
                    f"{image_shape}: the mask cache was built for other images; rebuild it"
                )
            return mask.astype(bool)
        if self.use_dataset_foreground:
            if sample.foreground is None:
                raise ValueError(
                    f"image {sample.image_id!r} has no dataset foreground (this layout has no "
                    f"object map): pass masks=... or use_dataset_foreground=False"
                )
            return np.asarray(sample.foreground, dtype=bool)
        return np.zeros(image_shape, dtype=bool)
