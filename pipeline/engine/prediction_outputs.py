"""The files a prediction writes, each set written whole or not at all.

One pair into a folder (`write_prediction`, the layout of pipeline.engine.stereo_prediction's
docstring), or many pairs by format (`pair_output_paths`, `pair_writers`). Every set goes
through `write_all_or_nothing` (pipeline.output_files.write_files): each file to a temporary
name in its folder, renamed into place only once all are written. A run killed midway leaves
no output file half-written; its hidden temporaries are removed by the next run that writes
into the same folders (pipeline.output_files).
"""

from __future__ import annotations

import io
import math
import numbers
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from pipeline.engine.model_evaluation import PREDICTIONS_FOLDER
from pipeline.engine.prediction_inputs import PairCalibration
from pipeline.errors import UserError
from pipeline.geometry import MIN_DISPARITY, depth_from_disparity
from pipeline.io import (
    KITTI_DISPARITY_SCALE,
    encode_disparity_png,
    encode_image,
    encode_pfm,
    encode_uint16_png,
)
from pipeline.output_files import write_bytes, write_files
from pipeline.viz import colorize_depth, colorize_disparity, encode_ply, points_from_depth

# KITTI's depth benchmark stores depth PNGs as uint16 metres * 256, like its disparity PNGs.
DEPTH_PNG_SCALE = KITTI_DISPARITY_SCALE


DEFAULT_POINT_CLOUD_MAX_DEPTH = 80.0  # m: the paper's evaluation range



class PredictionArgumentError(UserError, ValueError):
    """An argument of a prediction (calibration, depth range, output folder) cannot be used,
    or its output folder cannot take the files."""



def _require_number(value, what: str) -> None:
    """A number, not a string or another type (focal='360' from a config file, say)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise PredictionArgumentError(f"{what} must be a number, got {type(value).__name__} "
                                      f"{value!r}")


def _require_positive_finite(value: float, what: str) -> None:
    _require_number(value, what)
    if not (math.isfinite(value) and value > 0):
        raise PredictionArgumentError(f"{what} must be a positive, finite number, got {value}")



def check_depth_arguments(focal: float | None, baseline: float | None, cx: float | None,
                          cy: float | None, max_depth: float) -> None:
    """Raise PredictionArgumentError naming the argument (and its lrstereo flag) that is unusable."""
    if (focal is None) != (baseline is None):
        raise PredictionArgumentError("give both the focal length (--focal, px) and the baseline "
                                      "(--baseline, m) for depth, or neither")
    if focal is not None:
        _require_positive_finite(focal, "the focal length (--focal, px)")
        _require_positive_finite(baseline, "the baseline (--baseline, m)")
    for value, what in ((cx, "the principal point x (--cx, px)"),
                        (cy, "the principal point y (--cy, px)")):
        if value is not None:
            _require_number(value, what)
        if value is not None and not math.isfinite(value):
            raise PredictionArgumentError(f"{what} must be a finite number, got {value}")
    _require_positive_finite(max_depth, "the farthest depth (--max-depth, m)")



def output_paths(out_dir, with_depth: bool) -> dict[str, Path]:
    """{name: path} of the files a prediction writes into out_dir (the module docstring's list)."""
    out_dir = Path(out_dir)
    names = {"disparity": "disparity.png", "disparity_color": "disparity_color.png"}
    if with_depth:
        names.update({"depth_npy": "depth.npy", "depth_png": "depth.png",
                      "depth_color": "depth_color.png", "points": "points.ply"})
    return {name: out_dir / file_name for name, file_name in names.items()}



def check_output_folder(out_dir, with_depth: bool) -> None:
    """Raise PredictionArgumentError when out_dir, or a file it is to receive, is not writable
    as such: a file where the folder should be, or a folder where an output file should be."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise PredictionArgumentError(f"--out {out_dir} is a file, not a folder")
    for path in output_paths(out_dir, with_depth).values():
        if path.is_dir():
            raise PredictionArgumentError(f"{path} is a folder: remove it, or choose another --out")



def write_all_or_nothing(writers: dict[Path, Callable[[Path], None]]) -> None:
    """Write each file through `writers[path](temporary path)` in the path's folder, then rename
    all of them into place; when any write fails, none of the new files is left behind and an
    OSError is an OutputFileError naming the file (pipeline.output_files.write_files)."""
    write_files(writers)



def _bytes_writer(encode: Callable[[], bytes]) -> Callable[[Path], None]:
    """A writer for write_all_or_nothing: the file's bytes, encoded when the file is written."""
    return lambda temporary: temporary.write_bytes(encode())



def _npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()



def depth_map(disparity: np.ndarray, focal: float, baseline: float) -> np.ndarray:
    """Z = f * B / d (m) as float32; 0 where the disparity is not above MIN_DISPARITY."""
    disparity = np.asarray(disparity, dtype=np.float64)
    has_depth = np.isfinite(disparity) & (disparity > MIN_DISPARITY)
    depth = np.where(has_depth, depth_from_disparity(disparity, focal, baseline), 0.0)
    return depth.astype(np.float32)



def encode_depth_png(depth: np.ndarray) -> bytes:
    """uint16 depth * 256 (KITTI depth format) as PNG bytes; 0 for no depth or beyond the
    uint16 range."""
    raw = np.round(np.asarray(depth, dtype=np.float64) * DEPTH_PNG_SCALE)
    raw = np.where((raw > 0) & (raw <= np.iinfo(np.uint16).max), raw, 0).astype(np.uint16)
    return encode_uint16_png(raw)



def write_depth_png(path, depth: np.ndarray) -> None:
    """Write encode_depth_png(depth) to `path` (through pipeline.output_files)."""
    write_bytes(path, encode_depth_png(depth))



def write_prediction(out_dir, left_rgb: np.ndarray, disparity: np.ndarray,
                     focal: float | None = None, baseline: float | None = None,
                     cx: float | None = None, cy: float | None = None,
                     max_depth: float = DEFAULT_POINT_CLOUD_MAX_DEPTH) -> dict[str, Path]:
    """Write the outputs listed in the module docstring, all or none; returns {name: path}."""
    check_depth_arguments(focal, baseline, cx, cy, max_depth)
    with_depth = focal is not None
    check_output_folder(out_dir, with_depth)
    paths = output_paths(out_dir, with_depth)
    writers = {
        paths["disparity"]: _bytes_writer(lambda: encode_disparity_png(disparity)),
        paths["disparity_color"]: _bytes_writer(
            lambda: encode_image(colorize_disparity(disparity))),
    }
    if with_depth:
        cx, cy = PairCalibration(focal, baseline, cx, cy).principal_point(disparity.shape)
        depth = depth_map(disparity, focal, baseline)
        points, colors = points_from_depth(depth, left_rgb, focal, cx, cy, max_depth)
        writers.update({
            paths["depth_npy"]: _bytes_writer(lambda: _npy_bytes(depth)),
            paths["depth_png"]: _bytes_writer(lambda: encode_depth_png(depth)),
            paths["depth_color"]: _bytes_writer(
                lambda: encode_image(colorize_depth(depth, max_depth))),
            paths["points"]: _bytes_writer(lambda: encode_ply(points, colors)),
        })
    write_all_or_nothing(writers)
    return paths


OUTPUT_FORMATS = ("kitti", "middlebury", "depth", "color", "ply")


DEFAULT_OUTPUT_FORMATS = ("kitti",)


FORMATS_NEEDING_CALIBRATION = ("depth", "ply")


FORMATS_USING_CALIBRATION = ("depth", "color", "ply")  # color adds the depth colour map


MIDDLEBURY_FOLDER = "middlebury"


DEFAULT_METHOD_NAME = "LRPSMNet"  # the XXX of Middlebury's disp0XXX.pfm and timeXXX.txt



def pair_output_paths(out_dir, name: str, formats: Sequence[str], with_depth: bool,
                      method_name: str = DEFAULT_METHOD_NAME) -> dict[str, Path]:
    """{output: path} of one pair's files in the formats asked for (the module docstring)."""
    out_dir = Path(out_dir)
    paths = {}
    if "kitti" in formats:
        paths["kitti"] = out_dir / PREDICTIONS_FOLDER / f"{name}.png"
    if "middlebury" in formats:
        scene_dir = out_dir / MIDDLEBURY_FOLDER / name  # Middlebury: one folder per scene
        paths["middlebury_disparity"] = scene_dir / f"disp0{method_name}.pfm"
        paths["middlebury_time"] = scene_dir / f"time{method_name}.txt"
    if "depth" in formats:
        paths["depth_npy"] = out_dir / "depth" / f"{name}.npy"
        paths["depth_png"] = out_dir / "depth" / f"{name}.png"
    if "color" in formats:
        paths["disparity_color"] = out_dir / "color" / f"{name}_disparity.png"
        if with_depth:
            paths["depth_color"] = out_dir / "color" / f"{name}_depth.png"
    if "ply" in formats:
        paths["points"] = out_dir / "ply" / f"{name}.ply"
    return paths



def pair_writers(paths: dict[str, Path], left_rgb: np.ndarray, disparity: np.ndarray,
                  calibration: PairCalibration | None, max_depth: float,
                  model_seconds: float) -> dict[Path, Callable[[Path], None]]:
    """{path: write(temporary path)} for one pair's outputs (for write_all_or_nothing)."""
    writers = {}
    if "kitti" in paths:
        writers[paths["kitti"]] = _bytes_writer(lambda: encode_disparity_png(disparity))
    if "middlebury_disparity" in paths:
        writers[paths["middlebury_disparity"]] = _bytes_writer(lambda: encode_pfm(disparity))
        # Middlebury: "the file must contain only that number"
        writers[paths["middlebury_time"]] = _bytes_writer(
            lambda: f"{model_seconds:.6f}".encode("ascii"))
    if "disparity_color" in paths:
        writers[paths["disparity_color"]] = _bytes_writer(
            lambda: encode_image(colorize_disparity(disparity)))
    if calibration is not None:
        cx, cy = calibration.principal_point(disparity.shape)
        depth = depth_map(disparity, calibration.focal, calibration.baseline)
        if "depth_npy" in paths:
            writers[paths["depth_npy"]] = _bytes_writer(lambda: _npy_bytes(depth))
            writers[paths["depth_png"]] = _bytes_writer(lambda: encode_depth_png(depth))
        if "depth_color" in paths:
            writers[paths["depth_color"]] = _bytes_writer(
                lambda: encode_image(colorize_depth(depth, max_depth)))
        if "points" in paths:
            points, colors = points_from_depth(depth, left_rgb, calibration.focal, cx, cy,
                                               max_depth)
            writers[paths["points"]] = _bytes_writer(lambda: encode_ply(points, colors))
    return writers
