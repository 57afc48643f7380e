"""Where the fg/bg split's vehicle masks come from in training (`pretrain.masks`,
`finetune.masks`): the method's masks and the study's two controls.

- detector: the mask cache of the masks stage (the method: Mask R-CNN's vehicles).
- oracle: the dataset's own annotation (KITTI's obj_map, the synthetic benchmark's exact
  vehicles): what perfect masks would give.
- shuffled: the cached mask of ANOTHER image of the same size, paired once per seed: the same
  share of pixels and the same kind of layout (vehicles where the scenes put them) but no
  relation to this image's vehicles. If it trains as well as `detector`, the split's gain is a
  reweighting of pixels, not semantics.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

MASK_SOURCES = ("detector", "oracle", "shuffled")
# numpy stream of the shuffled pairing, apart from every other use of the seed
_SHUFFLE_STREAM = 7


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
