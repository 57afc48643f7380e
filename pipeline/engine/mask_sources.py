"""Where the fg/bg split's vehicle masks come from in training (`pretrain.masks`,
`finetune.masks`): the method's masks and the study's two controls.

- detector: the mask cache of the masks stage (the method: Mask R-CNN's vehicles).
- oracle: the dataset's own annotation (KITTI's obj_map, the synthetic benchmark's exact
  vehicles): what perfect masks would give.
- depth-matched: random pixels of the same image, as many as the cached mask marks among the
  pixels with ground truth and at the same true depths (disparity bins of DEPTH_MATCH_BIN_PX),
  drawn once per seed: the mask's share and depth distribution without its semantics. If it
  trains as well as `detector`, the split's gain is a reweighting of pixels, not semantics.
- shuffled: the cached mask of ANOTHER image of the same size, paired once per seed: the same
  share of pixels and vehicle-shaped, but its pixels lie at other depths than vehicles do (on
  the synthetic benchmark further away: docs/RESULTS.md, "What each mask source marks").
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

MASK_SOURCES = ("detector", "oracle", "depth-matched", "shuffled")
# numpy streams of the random masks, apart from every other use of the seed
_SHUFFLE_STREAM, _DEPTH_MATCH_STREAM = 7, 8
# the depth-matched masks match the true disparity in bins of this width (px): at KITTI's
# f * B, 0.25 px is 1.3 m of depth at 20 m and 4 m at 40 m
DEPTH_MATCH_BIN_PX = 0.25


class ShuffledMasks:
    """`mask(image_id)`: the mask `store` holds for another image of `ids` of the same shape.

    Each group of equal-shaped images is put in a random cycle (from `seed`) and every image
    takes the next one's mask, so no image keeps its own and each mask is used exactly once.
    """

    def __init__(self, store, ids, seed: int):
        by_shape = defaultdict(list)
        for image_id in ids:
            by_shape[np.shape(store.mask(image_id))].append(image_id)
        rng = np.random.default_rng([int(seed), _SHUFFLE_STREAM])
        self.partner = {}
        for shape, group in sorted(by_shape.items()):
            if len(group) < 2:
                raise ValueError(
                    f"masks shuffled: image {group[0]!r} is the only one of size {shape}, so no "
                    "other image's mask fits it; use masks: detector or oracle for this dataset"
                )
            cycle = [group[i] for i in rng.permutation(len(group))]
            self.partner.update(zip(cycle, cycle[1:] + cycle[:1]))
        self.store = store

    def mask(self, image_id: str) -> np.ndarray:
        return self.store.mask(self.partner[image_id])


def depth_matched_mask(mask: np.ndarray, disparity: np.ndarray, valid: np.ndarray,
                       rng: np.random.Generator) -> np.ndarray:
    """Random pixels with ground truth, as many per true-disparity bin as `mask` marks there."""
    has_truth = (valid & (disparity > 0)).ravel()
    bins = np.floor(disparity.ravel() / DEPTH_MATCH_BIN_PX).astype(np.int64)
    # the pixels with ground truth grouped by bin: bin value k's are candidates[start:stop]
    candidates = np.flatnonzero(has_truth)
    candidates = candidates[np.argsort(bins[candidates], kind="stable")]
    sorted_bins = bins[candidates]
    matched = np.zeros(mask.size, dtype=bool)
    wanted, counts = np.unique(bins[has_truth & mask.ravel()], return_counts=True)
    for value, count in zip(wanted, counts):
        start, stop = np.searchsorted(sorted_bins, [value, value + 1])
        matched[rng.choice(candidates[start:stop], size=count, replace=False)] = True
    matched = matched.reshape(mask.shape)
    return matched


class DepthMatchedMasks:
    """`mask(image_id)`: depth_matched_mask of `store`'s mask for each image of `reader`.

    Made once for every image at construction (it needs each image's ground truth: one pass
    over the reader), from a generator of (seed, image index), so a mask is the same in every
    DataLoader worker and epoch.
    """

    def __init__(self, store, reader, seed: int):
        self.masks = {}
        for index, image_id in enumerate(reader.ids):
            sample = reader.load(image_id)
            rng = np.random.default_rng([int(seed), _DEPTH_MATCH_STREAM, index])
            self.masks[image_id] = depth_matched_mask(
                np.asarray(store.mask(image_id), dtype=bool), sample.disparity, sample.valid, rng)

    def mask(self, image_id: str) -> np.ndarray:
        return self.masks[image_id]
