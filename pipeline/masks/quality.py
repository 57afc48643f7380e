"""How good the cached masks are: pixel agreement with a dataset's own vehicle masks.

Counts are pooled over all images before dividing (one big image, not a mean of per-image
ratios), so images with few vehicle pixels do not dominate.
"""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from pipeline.masks.store import MaskStore


def _ratio(numerator: int, denominator: int) -> float | None:
    return numerator / denominator if denominator else None


def mask_quality(store: MaskStore, reader, progress: bool = False) -> dict:
    """Foreground IoU, precision and recall of `store`'s masks vs `sample.foreground`.

    Only images with ground truth (sample.foreground not None, e.g. KITTI's obj_map > 0)
    count. A ratio with nothing to divide by is None (JSON null).
    """
    store.check(ids=reader.ids)
    intersection = predicted = actual = union = images = 0
    for index in tqdm(range(len(reader)), desc="mask quality", unit="img", disable=not progress):
        sample = reader[index]
        if sample.foreground is None:
            continue
        mask = store.mask(sample.image_id)
        if mask.shape != sample.foreground.shape:
            raise ValueError(
                f"{store.path}: mask of {sample.image_id} is {mask.shape}, the image is "
                f"{sample.foreground.shape}; the cache belongs to another dataset: rerun the masks stage"
            )
        truth = sample.foreground
        intersection += int(np.count_nonzero(mask & truth))
        union += int(np.count_nonzero(mask | truth))
        predicted += int(np.count_nonzero(mask))
        actual += int(np.count_nonzero(truth))
        images += 1
    return {
        "foreground_iou": _ratio(intersection, union),
        "precision": _ratio(intersection, predicted),
        "recall": _ratio(intersection, actual),
        "images": images,
        "predicted_pixels": predicted,
        "ground_truth_pixels": actual,
    }
