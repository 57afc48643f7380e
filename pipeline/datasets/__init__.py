"""Dataset readers (one per layout), the sample type, split lists and the synthetic renderer.

`make_reader(kind, root, **options)` builds a reader by name; each reader module documents the
folder layout it expects and the options it takes. `foreground_of(sample, masks)` is the one
rule for which vehicle mask a sample's fg/bg figures use.
"""

import inspect

import numpy as np

from pipeline.config_dicts import ConfigError
from pipeline.datasets.base import StereoReader
from pipeline.datasets.drivingstereo import DrivingStereoReader
from pipeline.datasets.kitti import Kitti2012Reader, Kitti2015Reader
from pipeline.datasets.rig_folder import RigFolderReader
from pipeline.datasets.sample import StereoSample
from pipeline.datasets.sceneflow import SceneFlowReader
from pipeline.io import DataFormatError

# kind (the name callers give, e.g. a config or a CLI flag) -> reader class
READERS = {
    "kitti2015": Kitti2015Reader,
    "kitti2012": Kitti2012Reader,
    "drivingstereo": DrivingStereoReader,
    "sceneflow": SceneFlowReader,
    "rig": RigFolderReader,
}


def make_reader(kind: str, root, **options) -> StereoReader:
    """A reader of the `kind` layout at `root`; `options` go to its class (see its docstring)."""
    if kind not in READERS:
        raise ConfigError(f"unknown dataset kind {kind!r}; choose one of {sorted(READERS)}")
    reader_class = READERS[kind]
    accepted = [name for name in inspect.signature(reader_class).parameters if name != "root"]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise ConfigError(f"{kind} reader has no option(s) {unknown}; its options are {accepted}")
    return reader_class(root, **options)


def foreground_of(sample: StereoSample, masks=None) -> np.ndarray | None:
    """The vehicle mask (H x W bool) that splits `sample` into fg/bg, or None without one.

    The dataset's own annotation (`sample.foreground`, KITTI's obj_map) wins where it exists;
    else `masks.mask(image_id)` of a mask cache (pipeline.masks.store.MaskStore), checked to be
    of the image's size.
    """
    if sample.foreground is not None or masks is None:
        return sample.foreground
    mask = np.asarray(masks.mask(sample.image_id), dtype=bool)
    if mask.shape != sample.disparity.shape:
        raise DataFormatError(
            getattr(masks, "path", "mask cache"),
            f"mask of image {sample.image_id!r} is {mask.shape[1]}x{mask.shape[0]} (W x H), the "
            f"image {sample.disparity.shape[1]}x{sample.disparity.shape[0]}: the cache was made "
            "for other images; make it again from this dataset's left images",
        )
    return mask


__all__ = [
    "READERS",
    "DrivingStereoReader",
    "Kitti2012Reader",
    "Kitti2015Reader",
    "RigFolderReader",
    "SceneFlowReader",
    "StereoReader",
    "StereoSample",
    "foreground_of",
    "make_reader",
]
