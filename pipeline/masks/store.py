"""The HDF5 mask cache: one file per dataset, one entry per image id.

Layout::

    /images/<image_id>/mask    H x W uint8 (0/1), the union of the vehicle instance masks
    /images/<image_id>/boxes   N x 4 float32, x0 y0 x1 y1 in pixels
    /images/<image_id>/scores  N float32
    /images/<image_id>/labels  N int32, in the detector's label space
    file attributes            detector settings (`cache_attrs`), each stored as a JSON string

Writes are deterministic: equal inputs give byte-identical files (no object times, pinned HDF5
format version, entries in sorted id order, no timestamps or paths in the attributes), and
atomic (pipeline.output_files: a temporary file in the same folder, flushed, then renamed), so
a crash never leaves a half-written cache under the final name.

Compression: gzip level 1, one chunk per mask. Measured once (docs/WHAT-WE-TRIED.md; 200
synthetic vehicle masks of 375 x 1242, 23 % foreground, ragged borders): none 93 MB, lzf 1.95 MB,
gzip-1 1.35 MB, gzip-4 0.91 MB; random read of one mask 0.2 / 0.9 / 0.4 / 1.1 ms. gzip-1 is
smaller than lzf and faster to read, while gzip-4 saves a few hundred kB per dataset for reads
and writes about twice as slow, and the training loader reads one mask per sample.

`foreground_masks` picks the foreground a dataset's fg/bg split uses: its own annotation, else
a cache (checked to hold every image), else none; with the line that says which.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from pipeline.errors import UserError
from pipeline.output_files import write_file

FORMAT_VERSION = 1
COMPRESSION = "gzip"
COMPRESSION_LEVEL = 1
# Pinned HDF5 file-format range so the same library writes the same bytes on every machine.
HDF5_LIBVER = ("v110", "v110")

FIX_HINT = "make the cache again (delete {path}, then rerun the masks stage or `lrstereo masks`)"


class MaskCacheError(UserError, ValueError):
    """The mask cache is missing, stale (other detector settings) or incomplete."""


@dataclass
class MaskEntry:
    """The detector's result for one image: union mask and the kept instances."""

    mask: np.ndarray  # H x W bool
    boxes: np.ndarray  # N x 4 float32
    scores: np.ndarray  # N float32
    labels: np.ndarray  # N int32

    def __post_init__(self):
        self.mask = np.asarray(self.mask).astype(bool)
        self.boxes = np.asarray(self.boxes, dtype=np.float32).reshape(-1, 4)
        self.scores = np.asarray(self.scores, dtype=np.float32).reshape(-1)
        self.labels = np.asarray(self.labels, dtype=np.int32).reshape(-1)
        if self.mask.ndim != 2:
            raise ValueError(f"mask must be H x W, got shape {self.mask.shape}")
        if not (len(self.boxes) == len(self.scores) == len(self.labels)):
            raise ValueError(
                f"instance arrays differ in length: {len(self.boxes)} boxes, "
                f"{len(self.scores)} scores, {len(self.labels)} labels"
            )


def cache_attrs(
    arch: str,
    weights_fingerprint: str,
    score_threshold: float,
    mask_threshold: float,
    classes,
    label_space: str,
    **extra,
) -> dict:
    """The detector settings a cache records and a consumer checks, in one canonical form."""
    attrs = {
        "arch": arch,
        "weights_fingerprint": weights_fingerprint,
        "score_threshold": float(score_threshold),
        "mask_threshold": float(mask_threshold),
        "classes": list(classes),
        "label_space": label_space,
        **extra,
    }
    return canonical_attrs(attrs)


def canonical_attrs(attrs: Mapping) -> dict:
    """`attrs` as stored and read back: compare canonical forms, never raw dicts."""
    # JSON round trip: tuples become lists, numpy scalars plain numbers; what is compared
    # after reading is exactly what was written.
    return json.loads(json.dumps(dict(attrs), sort_keys=True, default=_json_default))


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"mask cache attribute value {value!r} is not JSON-serialisable")


def _check_image_id(image_id: str) -> None:
    if not image_id or "/" in image_id or image_id in (".", ".."):
        raise ValueError(f"image id {image_id!r} cannot name an HDF5 entry (no '/' allowed)")


# --- writing --------------------------------------------------------------------------------

def open_for_writing(path, mode: str = "w") -> h5py.File:
    """An HDF5 file opened with the settings that make its bytes reproducible."""
    return h5py.File(path, mode, libver=HDF5_LIBVER, track_order=False)


def write_entry(
    h5file: h5py.File,
    image_id: str,
    entry: MaskEntry,
    compression: str | None = COMPRESSION,
    compression_opts: int | None = COMPRESSION_LEVEL,
) -> None:
    """Add one image's entry to an open file (used by the final store and the partial files).

    The compression arguments exist for the benchmark; the cache always uses the defaults.
    """
    _check_image_id(image_id)
    group = h5file.require_group("images").create_group(image_id)
    mask = entry.mask.astype(np.uint8)
    group.create_dataset(
        "mask",
        data=mask,
        chunks=mask.shape,  # one chunk: a random read decompresses exactly one mask
        compression=compression,
        compression_opts=compression_opts,
        track_times=False,
    )
    for name in ("boxes", "scores", "labels"):
        group.create_dataset(name, data=getattr(entry, name), track_times=False)


# What h5py and MaskEntry raise on a damaged file: OSError for a chunk that fails to decompress
# ("filter returned failure") or unreadable metadata, KeyError for a dataset that is gone,
# ValueError/RuntimeError for arrays or objects that no longer make sense.
CORRUPT_ENTRY_ERRORS = (OSError, KeyError, ValueError, RuntimeError)


@contextmanager
def corrupt_entry_is_a_cache_error(path, image_id: str) -> Iterator[None]:
    """Turn a failed read of one image's entry into a MaskCacheError naming file, id and fix.

    Without it a damaged byte surfaces as a bare `OSError: filter returned failure` mid-training,
    with no hint which file or what to do.
    """
    try:
        yield
    except MaskCacheError:
        raise
    except CORRUPT_ENTRY_ERRORS as error:
        raise MaskCacheError(
            f"mask cache {path} is corrupt: the entry of image {image_id!r} cannot be read "
            f"({type(error).__name__}: {error}). " + FIX_HINT.format(path=path)
        ) from error


def read_entry(h5file: h5py.File, image_id: str) -> MaskEntry:
    """One image's entry from an open cache or partial file (MaskCacheError when damaged)."""
    with corrupt_entry_is_a_cache_error(h5file.filename, image_id):
        group = h5file["images"][image_id]
        return MaskEntry(
            mask=group["mask"][()],
            boxes=group["boxes"][()],
            scores=group["scores"][()],
            labels=group["labels"][()],
        )


def write_attrs(h5file: h5py.File, attrs: Mapping) -> None:
    for key, value in sorted(canonical_attrs(attrs).items()):
        h5file.attrs[key] = json.dumps(value, sort_keys=True)


def read_attrs(h5file: h5py.File) -> dict:
    return {key: json.loads(value) for key, value in h5file.attrs.items()}


def write_mask_store(path, entries: Mapping[str, MaskEntry], attrs: Mapping) -> Path:
    """Write the final cache atomically: every entry in sorted id order, plus `attrs`.

    `entries` may be any mapping (a dict, or a lazy one reading from partial files).
    `image_count` and `format_version` are added to the attributes here.
    """
    ids = sorted(entries.keys())
    all_attrs = {**attrs, "image_count": len(ids), "format_version": FORMAT_VERSION}

    def write(temporary: Path) -> None:
        with open_for_writing(temporary) as h5file:
            write_attrs(h5file, all_attrs)
            h5file.require_group("images")
            for image_id in ids:
                write_entry(h5file, image_id, entries[image_id])

    return write_file(path, write)


# --- reading --------------------------------------------------------------------------------

class MaskStore:
    """Reader of one mask cache file.

    Opening checks the file exists and is a mask cache (`MaskCacheError` otherwise). The HDF5
    handle opens lazily and again in each process, so a store can travel into DataLoader
    workers (fork or spawn).
    """

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.is_file():
            raise MaskCacheError(
                f"mask cache {self.path} not found: " + FIX_HINT.format(path=self.path)
            )
        try:
            with h5py.File(self.path, "r") as h5file:
                self.attrs = read_attrs(h5file)
                self.ids = sorted(h5file["images"].keys()) if "images" in h5file else []
        except (OSError, json.JSONDecodeError) as error:
            raise MaskCacheError(
                f"{self.path} is not a readable mask cache ({error}): "
                + FIX_HINT.format(path=self.path)
            ) from error
        self._id_set = set(self.ids)
        self._h5file = None
        self._pid = None

    def _file(self) -> h5py.File:
        if self._h5file is None or self._pid != os.getpid():
            try:
                self._h5file = h5py.File(self.path, "r")
            except OSError as error:  # removed or overwritten since the store was made
                raise MaskCacheError(
                    f"mask cache {self.path} cannot be opened ({error}). "
                    + FIX_HINT.format(path=self.path)
                ) from error
            self._pid = os.getpid()
        return self._h5file

    def __contains__(self, image_id) -> bool:
        return image_id in self._id_set

    def __len__(self) -> int:
        return len(self.ids)

    def _require(self, image_id: str) -> None:
        if image_id not in self._id_set:
            raise MaskCacheError(
                f"{self.path} has no masks for image {image_id!r}: the cache is incomplete; "
                + FIX_HINT.format(path=self.path)
            )

    def mask(self, image_id: str) -> np.ndarray:
        """The union of the vehicle masks, H x W bool. MaskCacheError when the entry is damaged."""
        self._require(image_id)
        h5file = self._file()
        with corrupt_entry_is_a_cache_error(self.path, image_id):
            return h5file["images"][image_id]["mask"][()].astype(bool)

    def instances(self, image_id: str) -> dict:
        """The kept instances: boxes (N x 4), scores (N), labels (N) as numpy arrays."""
        self._require(image_id)
        h5file = self._file()
        with corrupt_entry_is_a_cache_error(self.path, image_id):
            group = h5file["images"][image_id]
            return {name: group[name][()] for name in ("boxes", "scores", "labels")}

    def entry(self, image_id: str) -> MaskEntry:
        self._require(image_id)
        return read_entry(self._file(), image_id)

    def check(self, expected_attrs: Mapping | None = None, ids=None) -> MaskStore:
        """Raise MaskCacheError when the cache was made with other settings or lacks ids.

        Each key of `expected_attrs` must equal the recorded value (compare the output of
        `cache_attrs`); every id in `ids` must have an entry. Returns the store.
        """
        expected = canonical_attrs({"format_version": FORMAT_VERSION, **(expected_attrs or {})})
        differences = [
            f"{key}={self.attrs.get(key, '<missing>')!r} (expected {value!r})"
            for key, value in sorted(expected.items())
            if self.attrs.get(key) != value
        ]
        if differences:
            raise MaskCacheError(
                f"mask cache {self.path} is stale, it was made with other detector settings: "
                + "; ".join(differences) + ". " + FIX_HINT.format(path=self.path)
            )
        if ids is not None:
            missing = [image_id for image_id in ids if image_id not in self._id_set]
            if missing:
                raise MaskCacheError(
                    f"mask cache {self.path} is incomplete: {len(missing)} image ids missing "
                    f"(first: {missing[:5]}). " + FIX_HINT.format(path=self.path)
                )
        return self

    def check_entries(self, ids) -> MaskStore:
        """Read the entry of every id in `ids` once: MaskCacheError naming the first that is
        damaged, before a training that would replace a finished checkpoint meets it mid-epoch.
        Returns the store."""
        for image_id in ids:
            self.entry(image_id)
        return self

    def close(self) -> None:
        if self._h5file is not None and self._pid == os.getpid():
            self._h5file.close()
        self._h5file = None

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.close()

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_h5file"] = None
        state["_pid"] = None
        return state


# --- which foreground a dataset's fg/bg split uses -------------------------------------------

def foreground_masks(masks_path, reader) -> tuple[MaskStore | None, str]:
    """(the mask cache to split `reader`'s fg/bg with, or None; a line saying which foreground
    is used), for `lrstereo evaluate`, `lrstereo stats` and the evaluate stage.

    The dataset's own annotation wins (as pipeline.datasets.foreground_of decides per image):
    a cache is opened only where the reader's samples have none, and checked to hold every
    image of the reader (MaskCacheError, naming the file and the fix, otherwise).
    `masks_path` None: no cache was given.
    """
    if reader[0].foreground is not None:
        unused = f"; {masks_path} is not used" if masks_path is not None else ""
        return None, f"foreground (fg/bg): the dataset's own annotation{unused}"
    if masks_path is None:
        return None, ("foreground (fg/bg): none, the dataset has no annotation of its own; "
                      "pass --masks masks.h5 (from `lrstereo masks`) to split fg/bg")
    store = MaskStore(masks_path).check(ids=reader.ids)
    return store, (f"foreground (fg/bg): the masks of {masks_path} (the dataset has no "
                   "annotation of its own)")
