"""Dataset readers (one per layout), the sample type, split lists and the synthetic renderer.

`make_reader(kind, root, **options)` builds a reader by name; each reader module documents the
folder layout it expects and the options it takes.
"""

import inspect

from pipeline.config_dicts import ConfigError
from pipeline.datasets.base import StereoReader
from pipeline.datasets.drivingstereo import DrivingStereoReader
from pipeline.datasets.kitti import Kitti2012Reader, Kitti2015Reader
from pipeline.datasets.sample import StereoSample
from pipeline.datasets.sceneflow import SceneFlowReader

# kind (the name callers give, e.g. a config or a CLI flag) -> reader class
READERS = {
    "kitti2015": Kitti2015Reader,
    "kitti2012": Kitti2012Reader,
    "drivingstereo": DrivingStereoReader,
    "sceneflow": SceneFlowReader,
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


__all__ = [
    "READERS",
    "DrivingStereoReader",
    "Kitti2012Reader",
    "Kitti2015Reader",
    "SceneFlowReader",
    "StereoReader",
    "StereoSample",
    "make_reader",
]
