"""Where the fg/bg split's vehicle masks come from in training (`pretrain.masks`,
`finetune.masks`): the method's masks and the study's controls.

- detector: the mask cache of the masks stage (the method: Mask R-CNN's vehicles).
- oracle: the dataset's own annotation (KITTI's obj_map, the synthetic benchmark's exact
  vehicles): what perfect masks would give.
- background-matched: random pixels of the same image that are NOT vehicles (outside the
  dataset's own vehicles and the cached mask, both grown by BACKGROUND_MARGIN_PX), as many as
  the cached mask marks among the pixels with ground truth and at the same true depths
  (disparity bins of DEPTH_MATCH_BIN_PX; where the background has too few pixels in a bin,
  the nearest bins give the rest), drawn once per seed: the mask's share and depth
  distribution without its semantics. If it trains as well as `detector`, the split's gain is
  a reweighting of pixels by depth, not semantics.
- background-matched-pooled: the same background pixels, matched over the whole training set
  instead of image by image, within depth bands (MATCH_BANDS_M): each image takes its own
  pixels per bin, then the nearest bins' of the same band, and a band's remaining shortfall is
  drawn from the other images' background in that band. So the set's marked pixels have the
  cached masks' share in every band where the set has background pixels; in a band where it
  has none (nearer than the road is visible) the control marks nothing there, and so fewer
  pixels (study.mask_statistics measures both). The per-image match, which fills a bin's
  shortfall from the image's nearest bins whatever their depth, matches the set's depths only
  approximately (docs/RESULTS.md, "What each mask source marks"); it is kept for the runs made
  with it.
- depth-matched-any: the same draw from ALL pixels with ground truth, vehicles included. A
  vehicle's face lies at nearly one depth and fills its thin bin, so most of these pixels are
  the vehicles themselves (docs/RESULTS.md, "What each mask source marks"): it re-marks the
  mask, and cannot tell semantics from reweighting. Kept for the runs made with it.
- shuffled: the cached mask of ANOTHER image of the same size, paired once per seed: the same
  share of pixels and vehicle-shaped, but its pixels lie at other depths than vehicles do (on
  the synthetic benchmark further away).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping

import cv2
import numpy as np

from pipeline.masks.store import MaskEntry, MaskStore, write_mask_store

MASK_SOURCES = ("detector", "oracle", "background-matched", "background-matched-pooled",
                "depth-matched-any", "shuffled")
# the sources drawn at random from the cached mask's pixel depths
DEPTH_MATCHED_SOURCES = ("background-matched", "background-matched-pooled", "depth-matched-any")
# numpy streams of the random masks, apart from every other use of the seed
_SHUFFLE_STREAM = 7
_DEPTH_MATCHED_STREAMS = {"depth-matched-any": 8, "background-matched": 9,
                          "background-matched-pooled": 10}
# the depth-matched masks match the true disparity in bins of this width (px): at KITTI's
# f * B, 0.25 px is 1.3 m of depth at 20 m and 4 m at 40 m
DEPTH_MATCH_BIN_PX = 0.25
# the pooled source's depth bands (m): the depth metrics' 10 m bins, with the first split at
# 5 m, nearer than which the embedded benchmark's road is not yet in view
MATCH_BANDS_M = (0.0, 5.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, np.inf)
# the background-matched masks keep this far (px) from every vehicle pixel: masks and
# annotations miss a vehicle's outline by a pixel or two
BACKGROUND_MARGIN_PX = 3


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


def _disparity_bins(disparity: np.ndarray) -> np.ndarray:
    return np.floor(disparity.ravel() / DEPTH_MATCH_BIN_PX).astype(np.int64)


def _draw_per_bin(bins: np.ndarray, candidates: np.ndarray, counts: np.ndarray,
                  size: int, rng: np.random.Generator) -> np.ndarray:
    """A boolean mask of `size` pixels: counts[k] random pixels of `candidates` (flat indices)
    whose bin is k, for every k."""
    candidates = candidates[np.argsort(bins[candidates], kind="stable")]
    sorted_bins = bins[candidates]
    chosen = np.zeros(size, dtype=bool)
    for value in np.flatnonzero(counts):
        start, stop = np.searchsorted(sorted_bins, [value, value + 1])
        chosen[rng.choice(candidates[start:stop], size=counts[value], replace=False)] = True
    return chosen


def _draw_candidates(mask: np.ndarray, disparity: np.ndarray, valid: np.ndarray,
                     excluded: np.ndarray | None):
    """(every pixel's bin, the flat indices a draw may take, the pixels per bin that `mask`
    marks with ground truth): the candidates have ground truth and lie outside `excluded`
    grown by BACKGROUND_MARGIN_PX (None: every pixel with ground truth)."""
    has_truth = (valid & (disparity > 0)).ravel()
    bins = _disparity_bins(disparity)
    allowed = has_truth if excluded is None else (
        has_truth & ~grown(excluded, BACKGROUND_MARGIN_PX).ravel())
    wanted = np.bincount(bins[has_truth & mask.ravel()], minlength=bins.max(initial=0) + 1)
    return bins, np.flatnonzero(allowed), wanted


def _background(mask: np.ndarray, vehicles: np.ndarray | None) -> np.ndarray:
    """What a background pixel keeps off: the cached mask and the dataset's own vehicles."""
    return mask if vehicles is None else (mask | np.asarray(vehicles, dtype=bool))


def depth_matched_mask(mask: np.ndarray, disparity: np.ndarray, valid: np.ndarray,
                       rng: np.random.Generator) -> np.ndarray:
    """Random pixels with ground truth, as many per true-disparity bin as `mask` marks there
    (the depth-matched-any source: vehicles included)."""
    bins, candidates, wanted = _draw_candidates(mask, disparity, valid, None)
    return _draw_per_bin(bins, candidates, wanted, mask.size, rng).reshape(mask.shape)


def matched_counts(wanted: np.ndarray, available: np.ndarray) -> np.ndarray:
    """How many pixels to draw from each bin: wanted[k] where bin k has them; a bin's shortfall
    is taken from the nearest bins with pixels to spare (the lower one first at equal
    distance), so the total is min(wanted.sum(), available.sum())."""
    take = np.minimum(wanted, available)
    missing, spare = wanted - take, available - take
    bins = len(wanted)
    for distance in range(1, bins):
        if not missing.any() or not spare.any():
            break
        for step in (-distance, distance):
            # bin k takes from bin k + step: each source bin serves one target in this pass
            targets = np.arange(max(0, -step), min(bins, bins - step))
            moved = np.minimum(missing[targets], spare[targets + step])
            take[targets + step] += moved
            spare[targets + step] -= moved
            missing[targets] -= moved
    return take


def pooled_counts(wanted: np.ndarray, available: np.ndarray, bands: np.ndarray,
                  rng: np.random.Generator) -> np.ndarray:
    """How many pixels to draw from each image's bins (arrays of images x bins; bands[i, k]:
    the depth band of image i's bin k): each image's own wanted[i, k] where it has them, then
    the nearest bins' of the same band in that image (matched_counts), and a band's shortfall
    over all images at random from the other images' pixels to spare in that band; where the
    set has none to spare it stays undrawn. So band b gets min(its wanted, its available)."""
    take = np.zeros_like(wanted)
    for band in np.unique(bands):
        in_band = bands == band
        for image in range(len(wanted)):
            cols = np.flatnonzero(in_band[image])
            take[image, cols] = matched_counts(wanted[image, cols], available[image, cols])
        shortfall = int(wanted[in_band].sum() - take[in_band].sum())
        spare = available[in_band] - take[in_band]
        extra = min(shortfall, int(spare.sum()))
        if extra:
            take[in_band] += rng.multivariate_hypergeometric(spare, extra)
    return take


def depth_bands(bins: int, focal_baseline: float) -> np.ndarray:
    """The MATCH_BANDS_M band of each disparity bin (by the depth at its middle)."""
    middle = (np.arange(bins) + 0.5) * DEPTH_MATCH_BIN_PX
    return np.digitize(focal_baseline / middle, MATCH_BANDS_M[1:-1])


def grown(mask: np.ndarray, margin: int) -> np.ndarray:
    """`mask` grown by `margin` px in every direction (a square neighbourhood)."""
    size = 2 * margin + 1
    kernel = np.ones((size, size), np.uint8)
    return cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)


def background_matched_mask(mask: np.ndarray, disparity: np.ndarray, valid: np.ndarray,
                            vehicles: np.ndarray | None, rng: np.random.Generator) -> np.ndarray:
    """Random background pixels with ground truth at the depths of `mask`'s pixels: outside
    `mask` and `vehicles` (the dataset's own, None where it has none), both grown by
    BACKGROUND_MARGIN_PX; per bin as many as `mask` marks there, or the nearest bins' pixels
    where the background has too few."""
    bins, candidates, wanted = _draw_candidates(mask, disparity, valid, _background(mask, vehicles))
    counts = matched_counts(wanted, np.bincount(bins[candidates], minlength=len(wanted)))
    return _draw_per_bin(bins, candidates, counts, mask.size, rng).reshape(mask.shape)


class DepthMatchedMasks:
    """`mask(image_id)`: the random mask of `source` (one of DEPTH_MATCHED_SOURCES) drawn from
    `store`'s mask for each image of `reader`.

    Drawn once for every image at construction (it needs each image's ground truth: one pass
    over the reader, two for the pooled source), from generators of (seed, source) and (seed,
    source, image index), so a mask is the same in every DataLoader worker and epoch. The
    masks go into a mask cache at `path` (pipeline.masks.store) as they are drawn and are read
    from there, as the detector's are: memory holds one image's at a time, not the set's (a
    bit a pixel would still be 7.7 GB over DrivingStereo's 174,437 training pairs). The pooled
    source also keeps two counts per image and disparity bin (int64: about 2 GB there, at some
    700 bins of 0.25 px).
    """

    def __init__(self, store, reader, seed: int, source: str, path):
        if source not in DEPTH_MATCHED_SOURCES:
            raise ValueError(f"source '{source}' is none of {DEPTH_MATCHED_SOURCES}")
        stream = _DEPTH_MATCHED_STREAMS[source]
        counts = None
        if source == "background-matched-pooled":
            counts = self._pooled_counts(store, reader, np.random.default_rng([int(seed), stream]))
        index = {image_id: i for i, image_id in enumerate(reader.ids)}

        def draw(image_id: str) -> MaskEntry:
            sample = reader.load(image_id)
            rng = np.random.default_rng([int(seed), stream, index[image_id]])
            cached = np.asarray(store.mask(image_id), dtype=bool)
            if source == "depth-matched-any":
                mask = depth_matched_mask(cached, sample.disparity, sample.valid, rng)
            elif source == "background-matched":
                mask = background_matched_mask(cached, sample.disparity, sample.valid,
                                               sample.foreground, rng)
            else:
                bins, candidates, _ = _draw_candidates(
                    cached, sample.disparity, sample.valid, _background(cached, sample.foreground))
                mask = _draw_per_bin(bins, candidates, counts[index[image_id]], cached.size,
                                     rng).reshape(cached.shape)
            return MaskEntry(mask=mask, boxes=np.zeros((0, 4)), scores=np.zeros(0),
                             labels=np.zeros(0))

        attrs = {"source": source, "seed": int(seed), "drawn_from": store.attrs}
        write_mask_store(path, _DrawnEntries(reader.ids, draw), attrs)
        self.store = MaskStore(path)

    @staticmethod
    def _pooled_counts(store, reader, rng: np.random.Generator) -> np.ndarray:
        """The pooled source's pixels per (image, bin): a first pass over the reader counts each
        image's wanted and background pixels per bin; pooled_counts shares them out."""
        wanted, available, focal_baselines = [], [], []
        for image_id in reader.ids:
            sample = reader.load(image_id)
            cached = np.asarray(store.mask(image_id), dtype=bool)
            bins, candidates, image_wanted = _draw_candidates(
                cached, sample.disparity, sample.valid, _background(cached, sample.foreground))
            wanted.append(image_wanted)
            available.append(np.bincount(bins[candidates], minlength=len(image_wanted)))
            focal_baselines.append(sample.focal_baseline)
        if not wanted:
            return np.zeros((0, 0), np.int64)
        length = max(len(row) for row in wanted)

        def table(rows):
            return np.stack([np.pad(row, (0, length - len(row))) for row in rows])

        bands = np.stack([depth_bands(length, fb) for fb in focal_baselines])
        return pooled_counts(table(wanted), table(available), bands, rng)

    def mask(self, image_id: str) -> np.ndarray:
        return self.store.mask(image_id)


class _DrawnEntries(Mapping):
    """The entries write_mask_store writes, each drawn as it is asked for (none kept)."""

    def __init__(self, ids, draw):
        self.ids, self.draw = list(ids), draw

    def __getitem__(self, image_id: str) -> MaskEntry:
        return self.draw(image_id)

    def __iter__(self):
        return iter(self.ids)

    def __len__(self) -> int:
        return len(self.ids)
