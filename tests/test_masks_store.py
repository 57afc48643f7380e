"""The HDF5 mask cache and the masks stage's loop: round trip, determinism, stale and incomplete
caches, resume after an interruption, and torchrun-style sharding (gloo, 2 processes)."""

from __future__ import annotations

import json
import re
import socket
import time

import cv2
import h5py
import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from pipeline.datasets import make_reader
from pipeline.datasets.training import StereoTrainingDataset
from pipeline.geometry import StereoCalibration
from pipeline.io import (
    CALIB_KEYS,
    read_image,
    write_calibration,
    write_disparity_png,
    write_image,
    write_label_png,
)
from pipeline.masks.detector import build_detector, weights_fingerprint
from pipeline.masks.label_spaces import VEHICLE_LABELS
from pipeline.masks.mask_cache_writer import (
    merge_partials,
    partial_path,
    predict_masks,
    shard_ids,
    write_mask_cache,
)
from pipeline.masks.quality import mask_quality
from pipeline.masks.store import (
    MaskCacheError,
    MaskEntry,
    MaskStore,
    cache_attrs,
    write_mask_store,
)

HEIGHT, WIDTH = 64, 96
FOREGROUND = sorted(VEHICLE_LABELS)


def write_tiny_kitti2015(root, num_images: int, seed: int = 0) -> list[str]:
    """A KITTI 2015 training layout of noise images with drawn box 'vehicles' (obj_map ids)."""
    rng = np.random.default_rng(seed)
    ids = [f"{index:06d}_10" for index in range(num_images)]
    calibration = StereoCalibration(focal=100.0, baseline=0.5)
    for image_id in ids:
        left = rng.integers(0, 255, (HEIGHT, WIDTH, 3), dtype=np.uint8)
        obj_map = np.zeros((HEIGHT, WIDTH), np.uint8)
        for instance in (1, 2):
            x0, y0 = int(rng.integers(0, WIDTH - 30)), int(rng.integers(0, HEIGHT - 20))
            cv2.rectangle(obj_map, (x0, y0), (x0 + 25, y0 + 15), instance, thickness=-1)
            left[obj_map == instance] = (200, 30, 30) if instance == 1 else (30, 30, 200)
        write_image(root / "image_2" / f"{image_id}.png", left)
        write_image(root / "image_3" / f"{image_id}.png", left)
        write_label_png(root / "obj_map" / f"{image_id}.png", obj_map)
        disparity = np.full((HEIGHT, WIDTH), 10.0, np.float32)
        write_disparity_png(root / "disp_occ_0" / f"{image_id}.png", disparity)
        write_disparity_png(root / "disp_noc_0" / f"{image_id}.png", disparity)
        write_calibration(
            root / "calib_cam_to_cam" / f"{image_id.split('_')[0]}.txt", calibration,
            *CALIB_KEYS["kitti2015"], cx=WIDTH / 2, cy=HEIGHT / 2,
        )
    return ids


def random_entry(rng, num_instances: int = 3) -> MaskEntry:
    mask = np.zeros((HEIGHT, WIDTH), bool)
    mask[rng.integers(0, 30):40, rng.integers(0, 50):70] = True
    return MaskEntry(
        mask=mask,
        boxes=rng.uniform(0, 60, (num_instances, 4)),
        scores=rng.uniform(0, 1, num_instances),
        labels=rng.integers(1, 7, num_instances),
    )


def example_attrs(score_threshold: float = 0.5) -> dict:
    return cache_attrs(
        arch="resnet18_fpn_light", weights_fingerprint="abc123", score_threshold=score_threshold,
        mask_threshold=0.5, classes=["car", "truck"], label_space="vehicles",
    )


def tiny_detector():
    torch.manual_seed(0)
    # Untrained: its detections are arbitrary but deterministic, which is all the loop needs.
    return build_detector(
        "resnet18_fpn_light", 7, None, min_size=HEIGHT, max_size=WIDTH, box_score_thresh=0.0,
        box_detections_per_img=5,
    )


def detector_attrs(detector, mask_threshold: float = 0.5) -> dict:
    return cache_attrs(
        arch="resnet18_fpn_light", weights_fingerprint=weights_fingerprint(detector),
        score_threshold=0.0, mask_threshold=mask_threshold, classes=["car", "truck", "van", "bus"],
        label_space="vehicles",
    )


def count_forward_calls(detector) -> list[int]:
    """Wrap the real detector's forward; the list collects the batch size of every call."""
    calls = []
    original_forward = detector.forward

    def counting_forward(images, targets=None):
        calls.append(len(images))
        return original_forward(images, targets)

    detector.forward = counting_forward
    return calls


# --- the store ------------------------------------------------------------------------------

def test_round_trip_keeps_masks_instances_and_attributes(tmp_path):
    rng = np.random.default_rng(1)
    entries = {"000002_10": random_entry(rng), "000001_10": random_entry(rng, 0)}
    path = write_mask_store(tmp_path / "masks.h5", entries, example_attrs())

    store = MaskStore(path)
    assert store.ids == ["000001_10", "000002_10"]
    for image_id, entry in entries.items():
        mask = store.mask(image_id)
        assert mask.dtype == bool and mask.shape == (HEIGHT, WIDTH)
        np.testing.assert_array_equal(mask, entry.mask)
        instances = store.instances(image_id)
        np.testing.assert_array_equal(instances["boxes"], entry.boxes)
        np.testing.assert_array_equal(instances["scores"], entry.scores)
        np.testing.assert_array_equal(instances["labels"], entry.labels)
    assert store.instances("000001_10")["boxes"].shape == (0, 4)
    assert store.attrs["classes"] == ["car", "truck"]
    assert store.attrs["score_threshold"] == 0.5
    assert store.attrs["image_count"] == 2
    assert store.attrs["format_version"] == 1
    store.check(example_attrs(), ids=["000001_10", "000002_10"])
    # Atomic write: nothing but the final file is left in the folder.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["masks.h5"]


def test_same_inputs_give_byte_identical_files(tmp_path):
    entries = {f"{i:06d}_10": random_entry(np.random.default_rng(i)) for i in range(3)}
    first = write_mask_store(tmp_path / "a.h5", entries, example_attrs())
    time.sleep(1.1)  # object modification times would differ now, were they stored
    reversed_entries = dict(reversed(list(entries.items())))
    second = write_mask_store(tmp_path / "b.h5", reversed_entries, example_attrs())
    assert first.read_bytes() == second.read_bytes()


def test_stale_cache_is_rejected_with_the_fix(tmp_path):
    path = write_mask_store(tmp_path / "masks.h5", {"000000_10": random_entry(np.random.default_rng(0))},
                            example_attrs(score_threshold=0.5))
    with pytest.raises(MaskCacheError, match="stale") as error:
        MaskStore(path).check(example_attrs(score_threshold=0.7))
    message = str(error.value)
    assert "score_threshold=0.5" in message and "0.7" in message
    assert str(path) in message and "rerun the masks stage" in message
    assert isinstance(error.value, ValueError)


def test_incomplete_cache_names_missing_ids(tmp_path):
    path = write_mask_store(tmp_path / "masks.h5", {"000000_10": random_entry(np.random.default_rng(0))},
                            example_attrs())
    store = MaskStore(path)
    with pytest.raises(MaskCacheError, match="incomplete.*000007_10"):
        store.check(example_attrs(), ids=["000000_10", "000007_10"])
    with pytest.raises(MaskCacheError, match="000007_10"):
        store.mask("000007_10")


def test_missing_or_broken_cache_file_is_a_mask_cache_error(tmp_path):
    with pytest.raises(MaskCacheError, match="not found.*rerun the masks stage"):
        MaskStore(tmp_path / "absent.h5")
    broken = tmp_path / "broken.h5"
    broken.write_bytes(b"not hdf5")
    with pytest.raises(MaskCacheError, match=f"delete {broken}"):
        MaskStore(broken)


def corrupt_mask_chunk(path, image_id: str) -> None:
    """Overwrite bytes in the middle of the compressed chunk of one image's mask, nothing else."""
    with h5py.File(path, "r") as h5file:
        chunk = h5file["images"][image_id]["mask"].id.get_chunk_info(0)
    data = bytearray(path.read_bytes())
    middle = chunk.byte_offset + chunk.size // 2
    data[middle:middle + 16] = bytes(16)
    path.write_bytes(bytes(data))


def test_corrupt_mask_chunk_names_the_file_the_image_and_the_fix(tmp_path):
    rng = np.random.default_rng(0)
    entries = {f"{i:06d}_10": random_entry(rng) for i in range(3)}
    path = write_mask_store(tmp_path / "masks.h5", entries, example_attrs())
    corrupt_mask_chunk(path, "000001_10")

    store = MaskStore(path)  # the metadata is intact: opening still works
    for read in (store.mask, store.entry):
        with pytest.raises(MaskCacheError) as error:
            read("000001_10")
        message = str(error.value)
        assert "corrupt" in message and str(path) in message and "'000001_10'" in message
        assert f"delete {path}, then rerun the masks stage" in message
        assert isinstance(error.value.__cause__, OSError)  # h5py's "filter returned failure"
    # The other entries, and the undamaged instance arrays of the damaged one, still read.
    np.testing.assert_array_equal(store.mask("000002_10"), entries["000002_10"].mask)
    np.testing.assert_array_equal(store.instances("000001_10")["scores"],
                                  entries["000001_10"].scores)


def test_corrupt_cache_error_reaches_the_user_through_dataloader_workers(tmp_path):
    ids = write_tiny_kitti2015(tmp_path / "training", 2)
    reader = make_reader("kitti2015", tmp_path / "training")
    entries = {image_id: MaskEntry(sample.foreground, np.zeros((0, 4)), [], [])
               for image_id, sample in zip(ids, reader)}
    path = write_mask_store(tmp_path / "masks.h5", entries, example_attrs())
    corrupt_mask_chunk(path, ids[1])
    dataset = StereoTrainingDataset(reader, crop_size=(32, 64), masks=MaskStore(path))
    loader = torch.utils.data.DataLoader(dataset, batch_size=1, num_workers=1)

    # DataLoader re-raises the worker's error as the same type, its message and traceback
    # inside: what the user sees still names the file, the image and the fix.
    expected = (f"(?s)in DataLoader worker.*{re.escape(str(path))} is corrupt.*{ids[1]}"
                f".*delete {re.escape(str(path))}")
    with pytest.raises(MaskCacheError, match=expected):
        list(loader)


# --- the masks stage's loop -----------------------------------------------------------------

def test_interrupted_run_resumes_without_redoing_images(tmp_path):
    ids = write_tiny_kitti2015(tmp_path / "training", 5)
    reader = make_reader("kitti2015", tmp_path / "training")
    detector = tiny_detector()
    calls = count_forward_calls(detector)
    attrs = detector_attrs(detector)
    out = tmp_path / "masks" / "kitti.h5"
    options = {"batch_size": 2, "score_threshold": 0.0, "mask_threshold": 0.5,
                   "foreground_labels": FOREGROUND, "progress": False}

    assert write_mask_cache(detector, reader, out, attrs, max_images=2, **options) is None
    assert not out.exists() and partial_path(out).exists()
    assert calls == [2]

    assert write_mask_cache(detector, reader, out, attrs, **options) == out
    assert calls == [2, 2, 1]  # the 3 remaining images only
    assert not partial_path(out).exists()
    store = MaskStore(out).check(attrs, ids=ids)
    assert store.attrs["foreground_labels"] == FOREGROUND

    # The resumed cache is byte-identical to one made in a single run.
    uninterrupted = tmp_path / "masks" / "once.h5"
    write_mask_cache(detector, reader, uninterrupted, attrs, **options)
    assert out.read_bytes() == uninterrupted.read_bytes()


def test_other_settings_start_the_partial_file_over(tmp_path):
    write_tiny_kitti2015(tmp_path / "training", 3)
    reader = make_reader("kitti2015", tmp_path / "training")
    detector = tiny_detector()
    calls = count_forward_calls(detector)
    out = tmp_path / "kitti.h5"
    common = {"batch_size": 1, "score_threshold": 0.0, "foreground_labels": FOREGROUND, "progress": False}

    write_mask_cache(detector, reader, out, detector_attrs(detector, 0.5), mask_threshold=0.5,
                     max_images=2, **common)
    assert len(calls) == 2
    write_mask_cache(detector, reader, out, detector_attrs(detector, 0.6), mask_threshold=0.6,
                     **common)
    assert len(calls) == 2 + 3  # all three again: the partial results were for 0.5
    assert MaskStore(out).attrs["mask_threshold"] == 0.6


def test_detector_prefilter_above_score_threshold_is_refused(tmp_path):
    write_tiny_kitti2015(tmp_path / "training", 1)
    reader = make_reader("kitti2015", tmp_path / "training")
    detector = tiny_detector()
    detector.roi_heads.score_thresh = 0.3
    with pytest.raises(ValueError, match="box_score_thresh"):
        write_mask_cache(detector, reader, tmp_path / "m.h5", {}, score_threshold=0.1,
                         foreground_labels=FOREGROUND, progress=False)


def test_mask_quality_against_obj_map(tmp_path):
    ids = write_tiny_kitti2015(tmp_path / "training", 2)
    reader = make_reader("kitti2015", tmp_path / "training")
    # Entry 0: exactly the ground truth; entry 1: the ground truth plus 100 wrong pixels.
    entries, truth = {}, {}
    for image_id, sample in zip(ids, reader):
        truth[image_id] = sample.foreground
        entries[image_id] = MaskEntry(sample.foreground.copy(), np.zeros((0, 4)), [], [])
    extra = ~truth[ids[1]]
    extra_pixels = np.flatnonzero(extra)[:100]
    entries[ids[1]].mask.reshape(-1)[extra_pixels] = True
    store = MaskStore(write_mask_store(tmp_path / "m.h5", entries, example_attrs()))

    quality = mask_quality(store, reader)
    true_pixels = int(sum(mask.sum() for mask in truth.values()))
    assert quality["images"] == 2
    assert quality["recall"] == 1.0
    assert quality["precision"] == pytest.approx(true_pixels / (true_pixels + 100))
    assert quality["foreground_iou"] == pytest.approx(true_pixels / (true_pixels + 100))
    json.dumps(quality)


# --- sharding under torchrun (gloo, 2 processes on the CPU) ---------------------------------

def test_shards_cover_all_ids_once():
    ids = [f"{i:06d}_10" for i in range(7)]
    shards = [shard_ids(ids, rank, 3) for rank in range(3)]
    assert shards[0] == ids[0::3]
    assert sorted(image_id for shard in shards for image_id in shard) == ids


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


# Every run of the stage in this test happens in its own process with one thread and batch
# size 1. Other thread counts or batch sizes change the detector's boxes and scores in their
# last bits on some CPUs (an Intel Xeon with AMX here: scores by ~1e-7, boxes by ~1e-5 px; see
# pipeline/masks/mask_cache_writer.py), and a byte comparison sees that. Holding both fixed leaves
# sharding and merging as the only difference between the files.
MASK_RUN_OPTIONS = {"batch_size": 1, "score_threshold": 0.0, "foreground_labels": FOREGROUND,
                    "progress": False}


def _sharded_worker(rank: int, world_size: int, port: int, root: str, out: str) -> None:
    import os

    import torch.distributed as dist

    # what torchrun sets for each process
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port),
                      WORLD_SIZE=str(world_size), RANK=str(rank), LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    detector = tiny_detector()
    reader = make_reader("kitti2015", root)
    write_mask_cache(detector, reader, out, detector_attrs(detector), **MASK_RUN_OPTIONS)
    assert not dist.is_initialized()  # the writer left the process group it joined


def _single_process_worker(_index: int, root: str, out: str, direct_out: str) -> None:
    """The stage in one process into `out`, and each image's detections straight from the
    detector (no partial file, no merge) into `direct_out`."""
    torch.set_num_threads(1)
    detector = tiny_detector()
    reader = make_reader("kitti2015", root)
    write_mask_cache(detector, reader, out, detector_attrs(detector), **MASK_RUN_OPTIONS)
    direct = {
        image_id: predict_masks(detector, [read_image(reader.left_path(image_id))], "cpu",
                                score_threshold=0.0, mask_threshold=0.5,
                                foreground_labels=FOREGROUND)[0]
        for image_id in reader.ids
    }
    write_mask_store(direct_out, direct, example_attrs())


def test_torchrun_shards_merge_into_the_single_process_file(tmp_path):
    root = str(tmp_path / "training")
    ids = write_tiny_kitti2015(tmp_path / "training", 3)
    sharded = tmp_path / "sharded.h5"
    mp.spawn(_sharded_worker, args=(2, _free_port(), root, str(sharded)), nprocs=2, join=True)
    assert not any(path.name.startswith("sharded.h5.partial") for path in tmp_path.iterdir())

    # The references, under the shards' conditions (see above).
    single, direct = tmp_path / "single.h5", tmp_path / "direct.h5"
    mp.spawn(_single_process_worker, args=(root, str(single), str(direct)), nprocs=1, join=True)
    # Entry by entry against the detector's own output: a merge that drops, repeats or swaps
    # entries fails here, even though the single-process run merges its one partial file too.
    sharded_store, direct_store = MaskStore(sharded), MaskStore(direct)
    assert sharded_store.ids == direct_store.ids == ids
    for image_id in ids:
        expected, merged = direct_store.entry(image_id), sharded_store.entry(image_id)
        for name in ("mask", "boxes", "scores", "labels"):
            np.testing.assert_array_equal(getattr(merged, name), getattr(expected, name),
                                          err_msg=f"{image_id} {name}")
    assert sharded.read_bytes() == single.read_bytes()


def test_merge_refuses_missing_shard_entries(tmp_path):
    rng = np.random.default_rng(0)
    partial = tmp_path / "m.h5.partial-0-of-2.h5"
    write_mask_store(partial, {"000000_10": random_entry(rng)}, example_attrs())
    with pytest.raises(MaskCacheError, match="000001_10"):
        merge_partials([partial], tmp_path / "m.h5", ["000000_10", "000001_10"], example_attrs())
    assert partial.exists() and not (tmp_path / "m.h5").exists()
