"""The stereo pairs to predict: found in two folders, two globs or a KITTI root, and read.

`pairs_from_folders`, `pairs_from_patterns` and `pairs_from_kitti_root` return
`StereoPairFiles` (name, left, right, optional KITTI calibration file), each pair named by
what names its outputs; `read_pair` reads one pair's images (or checks a pair of RGB arrays, as
the Python API takes them) and `read_kitti_calibration` its calibration. Errors name the flag
(--left-dir, --left, --kitti-root ...) or the argument, and what to give.
"""

from __future__ import annotations

import glob
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.datasets.kitti import GROUND_TRUTH_FRAME_SUFFIX, KITTI2015_LAYOUT
from pipeline.errors import UserError
from pipeline.io import (
    CALIB_KEYS,
    DataFormatError,
    read_calib_matrices,
    read_calibration,
    read_image,
)

# Files OpenCV reads that a folder of stereo images is likely to hold.
# the network's deepest features are 1/16 of the image (feature extraction 1/4, hourglass 1/4)
MIN_PAIR_SIDE = 16
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".pgm", ".tif", ".tiff", ".webp")


_MAX_NAMES_IN_ERROR = 3



class PredictionInputError(UserError, ValueError):
    """The pairs to predict cannot be found or matched (--left/--right, --left-dir/--right-dir,
    --kitti-root)."""



@dataclass(frozen=True)
class PairCalibration:
    """Focal length (px), baseline (m) and principal point (px; None = the image centre)."""

    focal: float
    baseline: float
    cx: float | None = None
    cy: float | None = None

    def principal_point(self, image_shape) -> tuple[float, float]:
        """(cx, cy) for an image of shape (H, W, ...): the given ones, else the image centre
        ((W - 1) / 2, (H - 1) / 2), as every depth output and point cloud takes it."""
        height, width = image_shape[:2]
        return ((width - 1) / 2.0 if self.cx is None else self.cx,
                (height - 1) / 2.0 if self.cy is None else self.cy)



@dataclass(frozen=True)
class StereoPairFiles:
    """One pair to predict; `name` names its outputs, `calibration_file` is a KITTI
    calib_cam_to_cam file (read only when a format uses the calibration)."""

    name: str
    left: Path
    right: Path
    calibration_file: Path | None = None



def listed_names(names: Sequence) -> str:
    shown = ", ".join(str(name) for name in names[:_MAX_NAMES_IN_ERROR])
    extra = len(names) - _MAX_NAMES_IN_ERROR
    return shown + (f" and {extra} more" if extra > 0 else "")



def _images_in(folder: Path, flag: str) -> dict[str, Path]:
    """{file name: path} of the images in `folder` (not its subfolders, not hidden files)."""
    if not folder.is_dir():
        what = "is a file, not a folder" if folder.exists() else "folder not found"
        raise PredictionInputError(f"{flag} {folder}: {what}")
    images = {path.name: path for path in folder.iterdir()
              if path.is_file() and not path.name.startswith(".")
              and path.suffix.lower() in IMAGE_SUFFIXES}
    if not images:
        raise PredictionInputError(f"{flag} {folder} holds no images "
                                   f"({', '.join(IMAGE_SUFFIXES)}): give the folder of the images")
    return images



def require_unique_names(pairs: list[StereoPairFiles], source: str) -> list[StereoPairFiles]:
    seen: dict[str, Path] = {}
    for pair in pairs:
        if pair.name in seen:
            raise PredictionInputError(
                f"{source}: {seen[pair.name]} and {pair.left} would write outputs of one name "
                f"'{pair.name}': give each left image its own file name"
            )
        seen[pair.name] = pair.left
    return pairs



def pairs_from_folders(left_dir, right_dir) -> list[StereoPairFiles]:
    """The pairs of two folders, matched by file name (a.png with a.png), in name order;
    each pair is named by the file's stem. Every image must have its partner."""
    left_dir, right_dir = Path(left_dir), Path(right_dir)
    left_images = _images_in(left_dir, "--left-dir")
    right_images = _images_in(right_dir, "--right-dir")
    sides = (("--left-dir", left_dir, left_images), ("--right-dir", right_dir, right_images))
    for (flag, folder, images), (other_flag, other_folder, other_images) in (sides,
                                                                           sides[::-1]):
        unmatched = sorted(set(images) - set(other_images))
        if unmatched:
            raise PredictionInputError(
                f"{other_flag} {other_folder} has no image named like {listed_names(unmatched)} of "
                f"{flag} {folder}: pairs are matched by file name, so both folders need the "
                "same names"
            )
    pairs = [StereoPairFiles(Path(name).stem, left_images[name], right_images[name])
             for name in sorted(left_images)]
    return require_unique_names(pairs, f"--left-dir {left_dir}")



def _has_glob_pattern(text: str) -> bool:
    return any(character in text for character in "*?[")



def is_single_pair(left: Sequence[str], right: Sequence[str]) -> bool:
    """True when --left and --right each name one file (no glob pattern): today's one-pair form."""
    return (len(left) == 1 and len(right) == 1
            and not _has_glob_pattern(str(left[0])) and not _has_glob_pattern(str(right[0])))



def _expand(patterns: Sequence[str], flag: str) -> list[Path]:
    """The files of file names and glob patterns (quoted, or already expanded by the shell)."""
    files = []
    for pattern in map(str, patterns):
        if _has_glob_pattern(pattern):
            matches = [Path(match) for match in glob.glob(pattern) if Path(match).is_file()]
            if not matches:
                raise PredictionInputError(f"{flag} '{pattern}' matches no file")
            files.extend(matches)
        elif Path(pattern).is_dir():
            raise PredictionInputError(f"{flag} {pattern} is a folder: give folders of pairs as "
                                       "--left-dir/--right-dir, or a glob such as 'DIR/*.png'")
        elif not Path(pattern).is_file():
            raise PredictionInputError(f"{flag} {pattern}: file not found")
        else:
            files.append(Path(pattern))
    return sorted(files, key=str)



def pairs_from_patterns(left: Sequence[str], right: Sequence[str]) -> list[StereoPairFiles]:
    """Pairs from files or glob patterns, matched in sorted path order (the k-th left file with
    the k-th right one), which also pairs Middlebury's and ETH3D's <scene>/im0.png with
    <scene>/im1.png. A pair is named by its left file's stem; when stems repeat (im0 in every
    scene folder), by the left file's folder name."""
    left_files, right_files = _expand(left, "--left"), _expand(right, "--right")
    if len(left_files) != len(right_files):
        raise PredictionInputError(
            f"--left {' '.join(map(str, left))} matches {len(left_files)} files but --right "
            f"{' '.join(map(str, right))} matches {len(right_files)}: pairs are matched in "
            "sorted order, so both sides must match as many files"
        )
    stems = [path.stem for path in left_files]
    folder_names = [path.parent.name for path in left_files]
    names = stems if len(set(stems)) == len(stems) else folder_names
    pairs = [StereoPairFiles(name, left_path, right_path)
             for name, left_path, right_path in zip(names, left_files, right_files)]
    return require_unique_names(pairs, "--left")



def pairs_from_kitti_root(root) -> list[StereoPairFiles]:
    """The `_10` frames of a KITTI 2015 training/ or testing/ folder (image_2/ left, image_3/
    right), named by image id NNNNNN_10, with calib_cam_to_cam/NNNNNN.txt when that folder is
    there."""
    root = Path(root)
    layout = KITTI2015_LAYOUT
    if not root.is_dir():
        raise PredictionInputError(f"--kitti-root {root}: folder not found (give the KITTI 2015 "
                                   f"training/ or testing/ folder, the one holding "
                                   f"{layout.left_dir}/)")
    left_dir, right_dir = root / layout.left_dir, root / layout.right_dir
    for folder, what in ((left_dir, "left"), (right_dir, "right")):
        if not folder.is_dir():
            raise PredictionInputError(f"--kitti-root {root} has no {folder.name}/ folder of "
                                       f"{what} images: give the folder holding "
                                       f"{layout.left_dir}/ and {layout.right_dir}/")
    ids = sorted(path.stem for path in left_dir.glob(f"*{GROUND_TRUTH_FRAME_SUFFIX}.png"))
    if not ids:
        raise PredictionInputError(f"--kitti-root {root}: {left_dir} holds no "
                                   f"NNNNNN{GROUND_TRUTH_FRAME_SUFFIX}.png frames")
    missing = [image_id for image_id in ids if not (right_dir / f"{image_id}.png").is_file()]
    if missing:
        raise PredictionInputError(f"--kitti-root {root}: {right_dir} lacks the right images "
                                   f"of {listed_names(missing)}")
    calib_dir = root / layout.calib_dir
    has_calibration = calib_dir.is_dir()
    return [StereoPairFiles(
        image_id, left_dir / f"{image_id}.png", right_dir / f"{image_id}.png",
        # the calibration file is named by the frame number, without the _10
        calib_dir / f"{image_id.removesuffix(GROUND_TRUTH_FRAME_SUFFIX)}.txt"
        if has_calibration else None,
    ) for image_id in ids]



def read_kitti_calibration(path) -> PairCalibration:
    """f, B and the principal point of a KITTI 2015 calib_cam_to_cam file (P_rect_02/03)."""
    left_key, right_key = CALIB_KEYS["kitti2015"]
    stereo = read_calibration(path, left_key, right_key)  # checks both matrices, f and B
    left_projection = read_calib_matrices(path)[left_key].reshape(3, 4)
    return PairCalibration(stereo.focal, stereo.baseline,
                           cx=float(left_projection[0, 2]), cy=float(left_projection[1, 2]))



def _rgb_array(image: np.ndarray, side: str) -> np.ndarray:
    """An image given as an array, checked: H x W x 3 uint8 RGB, at least one pixel."""
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3 or 0 in image.shape:
        raise PredictionInputError(
            f"the {side} image array is {' x '.join(map(str, image.shape))} {image.dtype}: give "
            "H x W x 3 uint8 RGB (as pipeline.io.read_image returns; OpenCV's cv2.imread gives "
            "BGR: convert with cv2.cvtColor(image, cv2.COLOR_BGR2RGB))"
        )
    return image



def _image_of(image, side: str) -> np.ndarray:
    """An image given as a file path or an array; anything else is refused by type."""
    if isinstance(image, np.ndarray):
        return _rgb_array(image, side)
    if isinstance(image, (str, os.PathLike)):
        return read_image(image)
    raise PredictionInputError(f"the {side} image is a {type(image).__name__}: give an image "
                               "file's path or an H x W x 3 uint8 RGB numpy array")


def check_pair_size(height: int, width: int, maxdisp: int) -> None:
    """Refuse a pair the network cannot see: lower or narrower than its deepest features' one
    cell (MIN_PAIR_SIDE px), or not wider than its disparity range (it would match beyond the
    image and return disparities the pair cannot hold)."""
    least_width = max(MIN_PAIR_SIDE, maxdisp + 1)
    if height < MIN_PAIR_SIDE or width < least_width:
        raise PredictionInputError(
            f"the pair is {width} x {height} px: this model (maxdisp {maxdisp}) needs at least "
            f"{least_width} x {MIN_PAIR_SIDE} (width x height): wider than its disparity range, "
            f"and at least one {MIN_PAIR_SIDE} px cell of its deepest features")


def read_pair(left, right) -> tuple[np.ndarray, np.ndarray]:
    """The left and right RGB images (H x W x 3 uint8) of two image files, or two such arrays
    (checked, not copied); DataFormatError naming the right file (PredictionInputError for
    arrays) when the sizes differ."""
    left_rgb, right_rgb = _image_of(left, "left"), _image_of(right, "right")
    if left_rgb.shape != right_rgb.shape:
        left_name = "" if isinstance(left, np.ndarray) else f" {left}"
        sizes = (f"right image is {right_rgb.shape[1]}x{right_rgb.shape[0]} but the left image"
                 f"{left_name} is {left_rgb.shape[1]}x{left_rgb.shape[0]}: give a rectified pair "
                 "of one size")
        if isinstance(right, np.ndarray):
            raise PredictionInputError(f"the {sizes}")
        raise DataFormatError(right, sizes)
    return left_rgb, right_rgb
