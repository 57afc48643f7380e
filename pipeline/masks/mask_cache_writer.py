"""The masks stage's work: run a detector over every left image of a reader, or over any images
named by id (what `lrstereo masks` does for a plain folder), into the cache (`write_mask_cache`).

Resumable: finished images go to a partial file next to the output (`<out>.partial.h5`, or
`<out>.partial-<rank>-of-<world>.h5` per rank under torchrun), written after every batch. A rerun
with the same settings skips the images already there; with other settings it starts over. The
final cache is written once everything is done, deterministically and atomically, and the
partial files are removed. The partial files are the one kind of file the project writes in place
(a batch at a time, each batch closed on disk before the next); a run killed midway leaves
them to resume from, and a damaged one is started over. A write that fails (a full disk, a
read-only folder) is an OutputFileError naming the file (pipeline.output_files).

`cache_replacement_problem` says when an existing output file is not a cache of the same
images and settings, which `lrstereo masks` refuses to replace without --overwrite.

Multi-GPU: under torchrun (WORLD_SIZE > 1) each rank takes the shard ids[rank::world] into its
own partial file; rank 0 waits at a barrier and merges the shards into the final file. A rerun
with another world size does not reuse the old shards' partial files (they are named by world).

What is reproducible:
- Same machine, same torch build, same thread count and same batch size: the cache file is
  byte-identical from run to run (measured in separate processes), and a sharded run whose
  ranks all use those settings merges into the same bytes as one process.
- Otherwise the masks are equal up to the float rounding of the CPU's kernels. Batching stacks
  the images into one tensor (padded to a multiple of 32), and the conv and matmul kernels pick
  their blocking by tensor shape and thread count, so sums run in another order. Measured by
  bench/bench_mask_determinism.py (Intel Xeon with AMX/avx512_bf16, 2 cores; 16 rendered
  128 x 416 images; 1 vs 2 threads, batch 1 vs 4 and 8; a random-weight light detector at score
  threshold 0 and one trained for 40 steps at 0.2): no union-mask pixel differed in any of
  them, but the files were not byte-identical: scores moved by up to 2.4e-7, boxes by under
  1e-5 px, FPN features by up to 1.7e-5 (batch 8 against one at a time). A mask pixel or an
  instance can still flip where a mask probability or a score lies within that rounding of
  its threshold; expect it to be rare.
  Note that torchrun sets OMP_NUM_THREADS=1 per rank, so a CPU cache made under torchrun
  differs in those last bits from one made by a single process with all cores. GPUs were not
  measured.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import h5py
import numpy as np
import torch
from tqdm import tqdm

from pipeline.io import read_image
from pipeline.masks.store import (
    MaskCacheError,
    MaskEntry,
    MaskStore,
    canonical_attrs,
    open_for_writing,
    read_attrs,
    read_entry,
    write_attrs,
    write_entry,
    write_mask_store,
)
from pipeline.output_files import check_output_file, failures_named
from pipeline.runtime import autocast, barrier, init_distributed, resolve_precision, teardown

ENTRY_DATASETS = {"mask", "boxes", "scores", "labels"}


# --- one batch through the detector ---------------------------------------------------------

def image_to_tensor(rgb: np.ndarray, device) -> torch.Tensor:
    """H x W x 3 uint8 RGB -> 3 x H x W float in [0, 1], as torchvision detectors take it."""
    return torch.from_numpy(np.ascontiguousarray(rgb)).to(device).permute(2, 0, 1).float() / 255.0


@torch.inference_mode()
def predict_masks(
    detector,
    images: list[np.ndarray],
    device,
    score_threshold: float,
    mask_threshold: float,
    foreground_labels,
    precision: str = "fp32",
) -> list[MaskEntry]:
    """Detect in a batch of RGB images; keep vehicle instances scoring >= score_threshold.

    The union mask holds the pixels whose mask probability is >= mask_threshold in any kept
    instance. precision: the forward pass's (pipeline.runtime).
    """
    detector.eval()
    with autocast(precision, torch.device(device)):
        outputs = detector([image_to_tensor(image, device) for image in images])
    wanted = torch.tensor(sorted(foreground_labels), dtype=torch.int64)
    entries = []
    for image, output in zip(images, outputs):
        labels = output["labels"].cpu()
        scores = output["scores"].float().cpu()  # float32 also after bf16/fp16 autocast
        keep = (scores >= score_threshold) & torch.isin(labels, wanted)
        masks = output["masks"][keep.to(output["masks"].device), 0] >= mask_threshold
        union = masks.any(dim=0).cpu().numpy() if len(masks) else np.zeros(image.shape[:2], bool)
        entries.append(
            MaskEntry(
                mask=union,
                boxes=output["boxes"].float().cpu()[keep].numpy(),
                scores=scores[keep].numpy(),
                labels=labels[keep].numpy(),
            )
        )
    return entries


# --- partial files --------------------------------------------------------------------------

def shard_ids(ids, rank: int, world_size: int) -> list[str]:
    """The ids one rank of `world_size` handles: every world_size-th, starting at rank."""
    return list(ids)[rank::world_size]


def partial_path(out_path, rank: int = 0, world_size: int = 1) -> Path:
    out_path = Path(out_path)
    if world_size == 1:
        return out_path.with_name(out_path.name + ".partial.h5")
    return out_path.with_name(f"{out_path.name}.partial-{rank}-of-{world_size}.h5")


def open_partial(path: Path, settings: Mapping) -> set[str]:
    """Prepare a partial file for `settings`; return the ids it already holds complete.

    A partial file made with other settings, or unreadable after a crash, is started over.
    """
    settings = canonical_attrs(settings)
    if path.exists():
        try:
            with open_for_writing(path, "a") as h5file:
                if read_attrs(h5file) == settings:
                    images = h5file.require_group("images")
                    finished = {key for key in images if set(images[key].keys()) >= ENTRY_DATASETS}
                    for key in set(images.keys()) - finished:  # cut off mid-write
                        del images[key]
                    return finished
        except (OSError, ValueError):
            pass  # unreadable: start over
        path.unlink()
    with failures_named(path), open_for_writing(path) as h5file:
        write_attrs(h5file, settings)
        h5file.require_group("images")
    return set()


def append_to_partial(path: Path, ids: list[str], entries: list[MaskEntry]) -> None:
    # Open and close per batch: a closed file is consistent on disk if the run dies later.
    with failures_named(path), open_for_writing(path, "a") as h5file:
        for image_id, entry in zip(ids, entries):
            write_entry(h5file, image_id, entry)


class _PartialEntries(Mapping):
    """The entries for `ids`, read lazily from the partial files that hold them."""

    def __init__(self, h5files: list[h5py.File], ids: list[str]):
        self._file_of = {}
        for h5file in h5files:
            for image_id in h5file["images"]:
                self._file_of.setdefault(image_id, h5file)
        self._ids = sorted(set(ids))
        missing = [image_id for image_id in self._ids if image_id not in self._file_of]
        if missing:
            raise MaskCacheError(
                f"cannot merge mask shards: {len(missing)} images have no masks in "
                f"{[h5file.filename for h5file in h5files]} (first: {missing[:5]}); rerun the "
                f"masks stage to finish them"
            )

    def __getitem__(self, image_id: str) -> MaskEntry:
        return read_entry(self._file_of[image_id], image_id)

    def __iter__(self):
        return iter(self._ids)

    def __len__(self) -> int:
        return len(self._ids)


def merge_partials(partial_paths, out_path, ids, attrs: Mapping) -> Path:
    """Write the final cache from the partial files (all `ids` must be there); remove them."""
    h5files = [h5py.File(path, "r") for path in partial_paths]
    try:
        write_mask_store(out_path, _PartialEntries(h5files, ids), attrs)
    finally:
        for h5file in h5files:
            h5file.close()
    for path in partial_paths:
        Path(path).unlink()
    return Path(out_path)


# --- the settings a cache records, and what an existing output file is ---------------------

def mask_cache_settings(attrs: Mapping, score_threshold: float, mask_threshold: float,
                        foreground_labels, precision: str) -> dict:
    """The attributes a cache made with these settings records (less image_count and
    format_version), in canonical form; `precision` as resolved (pipeline.runtime)."""
    settings = canonical_attrs({
        **attrs,
        "score_threshold": float(score_threshold),
        "mask_threshold": float(mask_threshold),
        "foreground_labels": sorted(int(label) for label in foreground_labels),
        "precision": precision,
    })
    for key in ("score_threshold", "mask_threshold"):
        if key in attrs and canonical_attrs({key: attrs[key]})[key] != settings[key]:
            raise ValueError(f"attrs[{key!r}]={attrs[key]} disagrees with the argument {settings[key]}")
    return settings


def cache_replacement_problem(out_path, settings: Mapping, ids) -> str | None:
    """Why writing the cache of `ids` to `out_path` would destroy what is there, or None: when
    there is no such file, or it is a mask cache made with `settings` (`mask_cache_settings`)
    of no image but `ids`, which a run makes again (or completes, for images added since)."""
    out_path = Path(out_path)
    if not out_path.exists():
        return None
    try:
        store = MaskStore(out_path)
    except MaskCacheError:
        return "it exists and is not a mask cache"
    with store:
        differing = sorted(key for key, value in canonical_attrs(settings).items()
                           if store.attrs.get(key) != value)
        if differing:
            return (f"it is a mask cache made with other settings ({', '.join(differing)} "
                    "differ)")
        others = sorted(set(store.ids) - set(ids))
        if others:
            return (f"it is a mask cache of other images too ({len(others)} not among these, "
                    f"first: {', '.join(others[:3])})")
    return None


# --- the stage's loop -----------------------------------------------------------------------

def write_mask_cache(
    detector,
    images,
    out_path,
    attrs: Mapping,
    batch_size: int = 1,
    device="cpu",
    score_threshold: float = 0.5,
    mask_threshold: float = 0.5,
    foreground_labels=(),
    progress: bool = True,
    max_images: int | None = None,
    precision: str = "fp32",
) -> Path | None:
    """Detect vehicles in `images` and write the mask cache `out_path`.

    images: a dataset reader (its left images, `reader.ids` / `reader.left_path`) or a mapping
    image id -> image file, in the order to process.

    `attrs` records the detector (see `store.cache_attrs`); the thresholds and foreground
    labels are added. `max_images` stops this run after that many new images (an interruption,
    for tests and time-boxed runs): the partial file stays and None is returned. Returns the
    final path once the cache is complete. precision: the detector's forward pass's
    (pipeline.runtime), recorded in the attributes like the thresholds.
    """
    image_paths = _image_paths(images)
    ids = list(image_paths)
    out_path = Path(out_path)
    device = torch.device(device)
    precision = resolve_precision(precision, device)  # recorded as run, auto resolved
    if detector.roi_heads.score_thresh > score_threshold:
        raise ValueError(
            f"the detector drops boxes below {detector.roi_heads.score_thresh} itself, above the "
            f"score threshold {score_threshold}: build it with box_score_thresh <= {score_threshold}"
        )
    settings = mask_cache_settings(attrs, score_threshold, mask_threshold, foreground_labels,
                                   precision)
    check_output_file(out_path)  # a folder of that name: said before any image is detected

    context = init_distributed(device)
    rank, world_size = context.rank, context.world_size
    my_partial = partial_path(out_path, rank, world_size)
    with failures_named(out_path):
        out_path.parent.mkdir(parents=True, exist_ok=True)
    finished = open_partial(my_partial, settings)
    todo = [image_id for image_id in shard_ids(ids, rank, world_size) if image_id not in finished]
    if max_images is not None:
        interrupted = len(todo) > max_images
        todo = todo[:max_images]
    else:
        interrupted = False

    detector.to(device)
    bar = tqdm(total=len(todo), desc=f"masks {out_path.name}", unit="img", disable=not progress)
    for start in range(0, len(todo), batch_size):
        batch_ids = todo[start:start + batch_size]
        images = [read_image(image_paths[image_id]) for image_id in batch_ids]
        entries = predict_masks(detector, images, device, score_threshold, mask_threshold,
                                foreground_labels, precision)
        append_to_partial(my_partial, batch_ids, entries)
        bar.update(len(batch_ids))
    bar.close()

    barrier(context)  # every shard's partial file is closed and complete from here on
    result = None
    if rank == 0:
        partials = [partial_path(out_path, shard, world_size) for shard in range(world_size)]
        if not interrupted and _all_present(partials, ids):
            result = merge_partials(partials, out_path, ids, settings)
    if context.enabled:
        barrier(context)  # the final file exists before any rank moves on
        if result is None and rank != 0 and out_path.exists() and not interrupted:
            result = out_path
    teardown(context)  # only a group this call created
    return result


def _image_paths(images) -> dict[str, Path]:
    if hasattr(images, "left_path"):  # a dataset reader
        return {image_id: images.left_path(image_id) for image_id in images.ids}
    return {image_id: Path(path) for image_id, path in images.items()}


def _all_present(partials: list[Path], ids) -> bool:
    present = set()
    for path in partials:
        if not path.exists():
            return False
        with h5py.File(path, "r") as h5file:
            present.update(h5file["images"].keys())
    return set(ids) <= present
