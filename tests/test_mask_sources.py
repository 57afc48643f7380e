"""The mask sources of the study's controls: the cache's masks, the dataset's own (oracle),
random background pixels at the mask's depths (background-matched), random pixels of any kind
at those depths (depth-matched-any), and another image's (shuffled).

Real rendered images and a real HDF5 mask cache; the training dataset the stages build
(stages/train.py `mask_source`) is read item by item, so what the loss would see is checked.
"""

from __future__ import annotations

import pickle
from dataclasses import replace

import numpy as np
import pytest
from engine_train_helper import TINY_TRAIN
from stage_scripts import load_stage

from pipeline.datasets import make_reader
from pipeline.datasets.synthetic import SynthConfig, render_dataset
from pipeline.datasets.training import StereoTrainingDataset
from pipeline.engine.mask_sources import (
    BACKGROUND_MARGIN_PX,
    DEPTH_MATCH_BIN_PX,
    MATCH_BANDS_M,
    DepthMatchedMasks,
    ShuffledMasks,
    background_matched_mask,
    depth_bands,
    depth_matched_mask,
    grown,
    matched_counts,
    pooled_counts,
)
from pipeline.engine.training_config import TrainConfig
from pipeline.masks.store import MaskEntry, MaskStore, cache_attrs, write_mask_store

mask_source = load_stage("train").mask_source  # stages/train.py

NO_INSTANCES = {"boxes": np.zeros((0, 4)), "scores": np.zeros(0), "labels": np.zeros(0)}


def write_store(path, masks: dict) -> MaskStore:
    entries = {image_id: MaskEntry(mask=mask, **NO_INSTANCES) for image_id, mask in masks.items()}
    write_mask_store(path, entries, cache_attrs("test", "hash", 0.2, 0.5, ["car"], "vehicles"))
    return MaskStore(path)


def numbered_masks(count: int, shape=(4, 6)) -> dict:
    """Image i's mask has i + 1 True pixels, so a mask tells whose it is."""
    masks = {}
    for i in range(count):
        mask = np.zeros(shape, bool)
        mask.flat[: i + 1] = True
        masks[f"{i:06d}_10"] = mask
    return masks


def test_shuffled_gives_every_image_another_images_mask_each_once(tmp_path):
    masks = numbered_masks(7)
    store = write_store(tmp_path / "m.h5", masks)
    shuffled = ShuffledMasks(store, list(masks), seed=3)
    owners = {}
    for image_id in masks:
        given = shuffled.mask(image_id)
        owners[image_id] = f"{int(given.sum()) - 1:06d}_10"
    assert all(owner != image_id for image_id, owner in owners.items())
    assert sorted(owners.values()) == sorted(masks)  # a permutation: each mask used once
    # the pairing is the seed's: the same again, another for another seed
    assert owners == {i: f"{int(ShuffledMasks(store, list(masks), 3).mask(i).sum()) - 1:06d}_10"
                      for i in masks}
    other = {i: int(ShuffledMasks(store, list(masks), 4).mask(i).sum()) for i in masks}
    assert other != {i: int(shuffled.mask(i).sum()) for i in masks}


def test_shuffled_pairs_only_images_of_the_same_size(tmp_path):
    masks = {**numbered_masks(3, (4, 6)),
             **{f"{i:06d}_10": np.ones((5, 7), bool) for i in range(3, 5)}}
    shuffled = ShuffledMasks(write_store(tmp_path / "m.h5", masks), list(masks), seed=0)
    for image_id, mask in masks.items():
        assert shuffled.mask(image_id).shape == mask.shape
    lone = {**numbered_masks(2), "000009_10": np.ones((5, 7), bool)}
    with pytest.raises(ValueError, match="000009_10.*only one of size"):
        ShuffledMasks(write_store(tmp_path / "lone.h5", lone), list(lone), seed=0)


def per_bin(selected, disparity, valid):
    chosen = selected & valid
    return np.bincount(np.floor(disparity[chosen] / DEPTH_MATCH_BIN_PX).astype(int),
                       minlength=200)


def per_band(selected, sample, has_truth):
    """Pixels of `selected` with ground truth per MATCH_BANDS_M depth band (by each bin's
    middle, as the pooled source bands them)."""
    bins = np.floor(sample.disparity[selected & has_truth] / DEPTH_MATCH_BIN_PX).astype(int)
    band_of_bin = depth_bands(bins.max(initial=0) + 1, sample.focal_baseline)
    return np.bincount(band_of_bin[bins], minlength=len(MATCH_BANDS_M) - 1)


def test_depth_matched_any_marks_as_many_pixels_per_depth_bin_elsewhere():
    rng = np.random.default_rng(0)
    disparity = rng.uniform(1, 40, (30, 50)).astype(np.float32)
    valid = rng.random((30, 50)) > 0.2
    mask = np.zeros((30, 50), bool)
    mask[5:15, 10:25] = True  # a vehicle-like block
    matched = depth_matched_mask(mask, disparity, valid, np.random.default_rng(1))
    assert np.array_equal(per_bin(matched, disparity, valid), per_bin(mask, disparity, valid))
    assert not (matched & ~valid).any()  # only pixels with ground truth
    assert (matched & ~mask).sum() > 0.5 * matched.sum()  # mostly not the mask's own pixels


def test_depth_matched_any_re_marks_a_vehicle_that_fills_its_depth_bins():
    """A vehicle's face at one depth: its bins hold little else, so the 'random' pixels are
    mostly the vehicle itself (why the background-matched source exists)."""
    disparity = np.tile(np.linspace(2, 60, 50, dtype=np.float32), (30, 1))  # depth by column
    vehicle = np.zeros((30, 50), bool)
    vehicle[8:20, 20:30] = True
    disparity[vehicle] = 30.1  # the face: one depth
    valid = np.ones((30, 50), bool)
    matched = depth_matched_mask(vehicle, disparity, valid, np.random.default_rng(2))
    assert (matched & vehicle).sum() > 0.8 * matched.sum()
    background = background_matched_mask(vehicle, disparity, valid, None,
                                         np.random.default_rng(2))
    assert not (background & grown(vehicle, BACKGROUND_MARGIN_PX)).any()


def test_background_matched_keeps_off_every_vehicle_and_matches_count_and_depths():
    rng = np.random.default_rng(0)
    disparity = rng.uniform(1, 40, (40, 60)).astype(np.float32)
    valid = rng.random((40, 60)) > 0.2
    detector = np.zeros((40, 60), bool)
    detector[5:15, 10:25] = True
    vehicles = np.zeros((40, 60), bool)
    vehicles[6:16, 12:26] = True     # the true vehicle, not quite the detector's
    vehicles[30:35, 40:50] = True    # and one the detector missed
    drawn = background_matched_mask(detector, disparity, valid, vehicles,
                                    np.random.default_rng(1))
    assert not (drawn & grown(detector | vehicles, BACKGROUND_MARGIN_PX)).any()
    assert not (drawn & ~valid).any()
    # plenty of background at every depth here: the same pixels per bin as the detector's
    assert np.array_equal(per_bin(drawn, disparity, valid), per_bin(detector, disparity, valid))
    again = background_matched_mask(detector, disparity, valid, vehicles, np.random.default_rng(1))
    assert np.array_equal(drawn, again)


def test_a_bin_short_of_background_takes_the_nearest_bins_pixels():
    wanted = np.array([0, 0, 5, 0, 0, 1])
    available = np.array([3, 1, 2, 2, 0, 9])
    take = matched_counts(wanted, available)
    # bin 2 gets its 2, then 1 from bin 1 (lower first at distance 1) and 2 from bin 3
    assert take.tolist() == [0, 1, 2, 2, 0, 1]
    assert take.sum() == wanted.sum() and (take <= available).all()
    # too little background in all: everything there is taken, no more
    assert matched_counts(np.array([4, 4]), np.array([1, 2])).tolist() == [1, 2]


def test_pooled_counts_fill_a_shortfall_within_its_depth_band_only():
    wanted = np.array([[4, 0, 2],
                       [0, 3, 0],
                       [0, 1, 0]])
    available = np.array([[1, 9, 9],
                          [5, 1, 0],
                          [0, 0, 0]])
    bands = np.array([[0, 0, 1]] * 3)  # bins 0 and 1 are one depth band, bin 2 another
    take = pooled_counts(wanted, available, bands, np.random.default_rng(0))
    assert (take <= available).all()
    # image 0 takes its own bin-0 pixel, then 3 of the nearest bin in its band; image 1 the
    # same; image 2 has no background, so its 1 comes from the others' spare in band 0
    assert take[0, 0] == 1 and take[0, 1] >= 3 and take[1].sum() >= 3
    assert not take[2].any()
    assert [take[bands == band].sum() for band in (0, 1)] == [8, 2]
    # a band with no background anywhere stays short: no other band's surplus fills it
    short = pooled_counts(np.array([[3, 0]]), np.array([[0, 50]]), np.array([[0, 1]]),
                          np.random.default_rng(0))
    assert short.tolist() == [[0, 0]]
    again = pooled_counts(wanted, available, bands, np.random.default_rng(0))
    assert np.array_equal(take, again)


def test_background_matched_pooled_matches_the_sets_depths_off_every_vehicle(tmp_path):
    render_dataset(tmp_path / "data", SynthConfig(num_images=6, seed=3, height=48, width=128),
                   progress=False)
    reader = make_reader("kitti2015", tmp_path / "data")
    samples = {image_id: reader.load(image_id) for image_id in reader.ids}
    truth = {image_id: sample.foreground for image_id, sample in samples.items()}
    store = write_store(tmp_path / "m.h5", truth)  # the cache marks exactly the vehicles
    pooled = DepthMatchedMasks(store, reader, seed=1, source="background-matched-pooled",
                               path=tmp_path / "pooled.h5")
    marked, wanted, background = (np.zeros(len(MATCH_BANDS_M) - 1, int) for _ in range(3))
    for image_id, sample in samples.items():
        mask = pooled.mask(image_id)
        has_truth = sample.valid & (sample.disparity > 0)
        assert not (mask & grown(truth[image_id], BACKGROUND_MARGIN_PX)).any()
        assert not (mask & ~has_truth).any()
        marked += per_band(mask, sample, has_truth)
        wanted += per_band(truth[image_id], sample, has_truth)
        background += per_band(~grown(truth[image_id], BACKGROUND_MARGIN_PX), sample, has_truth)
    # over the set, every depth band gets what the masks mark there, or all the background it has
    assert np.array_equal(marked, np.minimum(wanted, background))
    # the nearest band with vehicles has no road in view in these small images: left short
    assert ((marked < wanted) & (background == 0)).any()
    again = DepthMatchedMasks(store, reader, seed=1, source="background-matched-pooled",
                              path=tmp_path / "again.h5")
    assert all(np.array_equal(pooled.mask(i), again.mask(i)) for i in reader.ids)


def test_depth_matched_masks_are_drawn_into_a_mask_cache_and_read_from_it(tmp_path):
    """The drawn masks live in a file, not in memory: a real mask cache at the given path,
    one entry per image, that a DataLoader worker (a pickled copy) reads the same."""
    render_dataset(tmp_path / "data", SynthConfig(num_images=3, seed=2, height=48, width=128),
                   progress=False)
    reader = make_reader("kitti2015", tmp_path / "data")
    store = write_store(tmp_path / "m.h5", {i: reader.load(i).foreground for i in reader.ids})
    drawn = DepthMatchedMasks(store, reader, seed=4, source="background-matched",
                              path=tmp_path / "work" / "drawn.h5")
    on_disk = MaskStore(tmp_path / "work" / "drawn.h5")
    assert on_disk.ids == sorted(reader.ids)
    assert (on_disk.attrs["source"], on_disk.attrs["seed"]) == ("background-matched", 4)
    assert on_disk.attrs["drawn_from"] == store.attrs
    in_worker = pickle.loads(pickle.dumps(drawn))
    for image_id in reader.ids:
        mask = drawn.mask(image_id)
        assert mask.any() and mask.shape == store.mask(image_id).shape
        assert np.array_equal(on_disk.mask(image_id), mask)
        assert np.array_equal(in_worker.mask(image_id), mask)
    with pytest.raises(ValueError, match="source 'gt' is none of"):
        DepthMatchedMasks(store, reader, seed=4, source="gt", path=tmp_path / "gt.h5")


def test_training_items_carry_the_chosen_source(tmp_path):
    render_dataset(tmp_path / "data", SynthConfig(num_images=4, seed=5, height=48, width=128),
                   progress=False)
    reader = make_reader("kitti2015", tmp_path / "data")
    truth = {image_id: reader.load(image_id).foreground for image_id in reader.ids}
    # a cache unlike the truth (its inverse), so each source is told apart
    store = write_store(tmp_path / "m.h5", {i: ~mask for i, mask in truth.items()})

    def foregrounds(source: str) -> dict:
        recipe = replace(TINY_TRAIN, masks=source)
        dataset = StereoTrainingDataset(reader, crop_size=(48, 128), train=False,
                                        **mask_source(recipe, store, reader, tmp_path / source))
        return {item["image_id"]: item["foreground"].numpy() for item in dataset}

    detector, oracle, shuffled, matched, background, pooled = (
        foregrounds(s) for s in ("detector", "oracle", "shuffled", "depth-matched-any",
                                 "background-matched", "background-matched-pooled"))
    expected, expected_background, expected_pooled = (
        DepthMatchedMasks(store, reader, TINY_TRAIN.seed, source, tmp_path / f"{source}.h5")
        for source in ("depth-matched-any", "background-matched", "background-matched-pooled"))
    for image_id in reader.ids:
        assert np.array_equal(detector[image_id], ~truth[image_id])
        assert np.array_equal(oracle[image_id], truth[image_id])
        assert not np.array_equal(shuffled[image_id], ~truth[image_id])
        assert np.array_equal(matched[image_id], expected.mask(image_id))
        assert np.array_equal(background[image_id], expected_background.mask(image_id))
        assert np.array_equal(pooled[image_id], expected_pooled.mask(image_id))
        has_truth = reader.load(image_id).valid
        assert matched[image_id].sum() == (~truth[image_id] & has_truth).sum()
    cached = sorted(int((~m).sum()) for m in truth.values())
    assert sorted(int(m.sum()) for m in shuffled.values()) == cached  # the same pixel shares


def test_an_unknown_source_is_refused_naming_the_choices():
    with pytest.raises(ValueError, match="masks 'gt'.*detector.*oracle.*background-matched.*"
                                         "background-matched-pooled.*depth-matched-any.*shuffled"):
        TrainConfig(masks="gt")
