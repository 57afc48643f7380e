"""Pixel statistics of a stereo dataset: foreground/background x near/far (paper Table 1).

Every valid ground-truth pixel falls in one of four groups: foreground (a vehicle, from the
sample's own object map, or from a mask cache where the dataset has none) or background, at a
depth Z = f * B / d up to `near_far_depth` (near) or beyond it (far). The paper reports their
shares of all valid pixels for KITTI 2015:
fg 14.90 % near + 1.91 % far, bg 64.79 % near + 18.40 % far (near/far at 20 m).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from tqdm import tqdm

from pipeline.datasets import foreground_of
from pipeline.datasets.sample import StereoSample
from pipeline.errors import UserError
from pipeline.geometry import depth_from_disparity

GROUPS = ("fg_near", "fg_far", "bg_near", "bg_far")


class PixelStatisticsError(UserError, ValueError):
    """The samples cannot be counted: no foreground mask, no image or no valid pixel."""


def _group_counts(sample: StereoSample, near_far_depth: float, masks=None) -> dict[str, int]:
    """Valid-pixel counts of the four groups in one sample."""
    mask = foreground_of(sample, masks)
    if mask is None:
        raise PixelStatisticsError(
            f"image {sample.image_id} has no foreground mask: pixel statistics need the "
            "dataset's own (KITTI 2015 obj_map/ next to image_2/, a rig folder's foreground/) "
            "or a mask cache of its left images (`lrstereo stats --masks masks.h5`)"
        )
    valid = np.asarray(sample.valid, dtype=bool)
    foreground = np.asarray(mask, dtype=bool) & valid
    background = valid & ~foreground
    depth = depth_from_disparity(sample.disparity, sample.focal, sample.baseline)
    near = depth <= near_far_depth
    return {
        "fg_near": int(np.count_nonzero(foreground & near)),
        "fg_far": int(np.count_nonzero(foreground & ~near)),
        "bg_near": int(np.count_nonzero(background & near)),
        "bg_far": int(np.count_nonzero(background & ~near)),
    }


def pixel_statistics(samples: Iterable[StereoSample], near_far_depth: float = 20.0,
                     progress: bool = False, masks=None) -> dict:
    """Counts and shares (percent of all valid pixels) of fg/bg x (<= near_far_depth, beyond).

    `masks` (a MaskStore: `mask(image_id)` -> H x W bool) gives the foreground of samples
    without their own; the dataset's own wins where it exists.

    Returns a JSON-serialisable dict:
    {"images": N, "valid_pixels": V, "near_far_depth": 20.0,
     "counts": {"fg_near": ..., "fg_far": ..., "bg_near": ..., "bg_far": ...},
     "percent": {same keys, summing to 100}, "foreground_percent": ..., "far_percent": ...}.
    """
    counts = dict.fromkeys(GROUPS, 0)
    images = 0
    for sample in tqdm(samples, desc="stats", unit="image", disable=not progress):
        for group, count in _group_counts(sample, near_far_depth, masks).items():
            counts[group] += count
        images += 1
    if images == 0:
        raise PixelStatisticsError("pixel statistics of an empty dataset: no images given")
    total = sum(counts.values())
    if total == 0:
        raise PixelStatisticsError(
            f"none of the {images} images has a valid ground-truth pixel: pixel statistics need "
            "disparity maps (a rig folder holds them in disparity/<name>.png)"
        )
    percent = {group: 100.0 * count / total for group, count in counts.items()}
    return {
        "images": images,
        "valid_pixels": total,
        "near_far_depth": float(near_far_depth),
        "counts": counts,
        "percent": percent,
        "foreground_percent": percent["fg_near"] + percent["fg_far"],
        "far_percent": percent["fg_far"] + percent["bg_far"],
    }
