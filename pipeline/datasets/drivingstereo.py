"""Reader for DrivingStereo (Yang et al., CVPR 2019), half or full resolution.

Expected layout under the root (the DrivingStereo folder, archives unzipped in place), as the
dataset's download page and public loaders arrange it:

    train-left-image/<sequence>/<frame>.jpg          training archive (half resolution)
    train-right-image/<sequence>/<frame>.jpg
    train-disparity-map/<sequence>/<frame>.png
    test-left-image/left-image-half-size/<frame>.jpg     test archive, one folder per resolution
    test-left-image/left-image-full-size/<frame>.jpg
    test-right-image/right-image-{half,full}-size/<frame>.jpg
    test-disparity-map/disparity-map-{half,full}-size/<frame>.png
    calib/half-image-calib/<sequence>.txt            one calibration file per sequence
    calib/full-image-calib/<sequence>.txt

`<frame>` is `<sequence>_<timestamp>`, e.g. `2018-07-11-14-48-52_2018-07-11-15-09-57-577`; the
image id is this stem (unique across sequences), and the sequence is the part before the first
`_`. Inside `<split>-left-image/` the reader uses the `left-image-<resolution>-size/` subfolder
where there is one, else the folder itself; frames may sit in sequence subfolders or directly
in it. Right images and disparity maps sit at the same relative path. Pass `calib_dir` where the
calibration files live elsewhere (some copies name it `calib_train/`).

Disparity PNGs are uint16: disparity = value / 256 at half resolution (about 881x400) and
value / 128 at full resolution; 0 = no ground truth. There is no object map (foreground None).

Calibration files are KITTI-like with the rectified projections `P_rect_101` (left) and
`P_rect_103` (right) and the extrinsic translations `T_101`, `T_103` (metres). f is
P_rect_101[0, 0]. The baseline is |T_103 - T_101| where the file has T_103: public loaders
report that -P_rect_103[0, 3] / f comes out about twice the true baseline in the half-image
files, so the translation is the reliable source; without T_103 the baseline comes from the
projection matrices as for KITTI.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.datasets import base  # the checks every reader shares
from pipeline.datasets.sample import StereoSample
from pipeline.geometry import StereoCalibration
from pipeline.io import (
    CALIB_KEYS,
    DRIVINGSTEREO_FULL_DISPARITY_SCALE,
    KITTI_DISPARITY_SCALE,
    DataFormatError,
    read_calib_matrices,
    read_calibration,
    read_disparity_png,
)

DISPARITY_SCALES = {"half": KITTI_DISPARITY_SCALE, "full": DRIVINGSTEREO_FULL_DISPARITY_SCALE}
SPLITS = ("train", "test")

# Extrinsic translation keys of the left and right cameras (metres).
LEFT_TRANSLATION_KEY = "T_101"
RIGHT_TRANSLATION_KEY = "T_103"


def read_drivingstereo_calibration(path) -> StereoCalibration:
    """f from P_rect_101; B from |T_103 - T_101| when present, else from the projections."""
    left_key, right_key = CALIB_KEYS["drivingstereo"]
    matrices = read_calib_matrices(path)
    if RIGHT_TRANSLATION_KEY not in matrices:
        return read_calibration(path, left_key, right_key)
    if left_key not in matrices or matrices[left_key].size != 12:
        raise DataFormatError(path, f"calibration key '{left_key}' (3x4, 12 values) not found")
    focal = float(matrices[left_key][0])
    if not (np.isfinite(focal) and focal > 0):
        raise DataFormatError(path, f"'{left_key}' has focal length {focal}, expected a finite "
                                    "value > 0")
    right_translation = matrices[RIGHT_TRANSLATION_KEY]
    left_translation = matrices.get(LEFT_TRANSLATION_KEY, np.zeros(3))
    if right_translation.size != 3 or left_translation.size != 3:
        raise DataFormatError(
            path, f"'{LEFT_TRANSLATION_KEY}'/'{RIGHT_TRANSLATION_KEY}' must hold 3 values each"
        )
    baseline = float(np.linalg.norm(right_translation - left_translation))
    if not (np.isfinite(baseline) and baseline > 0):
        raise DataFormatError(path, f"baseline from '{LEFT_TRANSLATION_KEY}'/"
                                    f"'{RIGHT_TRANSLATION_KEY}' is {baseline}, expected a finite "
                                    "value > 0")
    return StereoCalibration(focal=focal, baseline=baseline)


def _resolution_folder(split_dir: Path, kind: str, resolution: str) -> Path:
    """`<split>-left-image/left-image-half-size/` where it exists, else the split folder."""
    subfolder = split_dir / f"{kind}-{resolution}-size"
    return subfolder if subfolder.is_dir() else split_dir


class DrivingStereoReader(base.StereoReader):
    """DrivingStereo as a sequence of `StereoSample`.

    resolution: "half" or "full" (chooses the image folders, disparity scale and calibration).
    split: "train" or "test" (the `train-*` or `test-*` folders).
    calib_dir: folder of `<sequence>.txt` files; default `calib/<resolution>-image-calib/`.
    ids / split_file: serve these image ids instead of all frames sorted.
    """

    def __init__(self, root, resolution: str = "half", split: str = "train", calib_dir=None,
                 ids=None, split_file=None):
        if resolution not in DISPARITY_SCALES:
            raise ValueError(
                f"resolution must be one of {sorted(DISPARITY_SCALES)}, got {resolution!r}"
            )
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        root = base.require_root(root, "the DrivingStereo folder (holding train-left-image/)")
        self.resolution = resolution
        self.disparity_scale = DISPARITY_SCALES[resolution]
        left_split_dir = base.require_dir(root / f"{split}-left-image", "left images <frame>.jpg")
        right_split_dir = base.require_dir(root / f"{split}-right-image", "right images <frame>.jpg")
        disparity_split_dir = base.require_dir(root / f"{split}-disparity-map", "uint16 disparity PNGs")
        self.left_dir = _resolution_folder(left_split_dir, "left-image", resolution)
        self.right_dir = _resolution_folder(right_split_dir, "right-image", resolution)
        self.disparity_dir = _resolution_folder(disparity_split_dir, "disparity-map", resolution)
        default_calib = root / "calib" / f"{resolution}-image-calib"
        self.calib_dir = base.require_dir(calib_dir or default_calib, "calibration files <sequence>.txt")

        # image id -> left image path relative to left_dir (frames may sit in sequence folders)
        self._relative_paths: dict[str, Path] = {}
        for path in self.left_dir.rglob("*.jpg"):
            relative = path.relative_to(self.left_dir)
            if path.stem in self._relative_paths:
                raise DataFormatError(path, f"frame name also found at {self.left_path(path.stem)}")
            self._relative_paths[path.stem] = relative
        super().__init__(root, base.select_ids(list(self._relative_paths), root, ids, split_file))

        base.require_files((self._right_path(i) for i in self.ids), "right image")
        base.require_files((self._disparity_path(i) for i in self.ids), "disparity PNG")
        base.require_files(sorted({self.calib_path(i) for i in self.ids}), "calibration file")

    def left_path(self, image_id: str) -> Path:
        return self.left_dir / self._relative_paths[image_id]

    def _right_path(self, image_id: str) -> Path:
        return self.right_dir / self._relative_paths[image_id]

    def _disparity_path(self, image_id: str) -> Path:
        return self.disparity_dir / self._relative_paths[image_id].with_suffix(".png")

    def calib_path(self, image_id: str) -> Path:
        sequence = image_id.split("_")[0]
        return self.calib_dir / f"{sequence}.txt"

    def files(self, image_id: str) -> list[Path]:
        return [self.left_path(image_id), self._right_path(image_id),
                self._disparity_path(image_id), self.calib_path(image_id)]

    def load(self, image_id: str) -> StereoSample:
        left_path = self.left_path(image_id)
        right_path = self._right_path(image_id)
        disparity_path = self._disparity_path(image_id)

        left, right = base.read_stereo_pair(left_path, right_path)
        disparity = read_disparity_png(disparity_path, scale=self.disparity_scale)
        base.check_same_size(left, left_path, disparity, disparity_path)
        disparity, valid = base.disparity_and_valid(disparity)
        calibration = read_drivingstereo_calibration(self.calib_path(image_id))
        return StereoSample(
            image_id=image_id, left=left, right=right, disparity=disparity, valid=valid,
            focal=calibration.focal, baseline=calibration.baseline, foreground=None,
        )
