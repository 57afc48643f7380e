"""Reader for the Scene Flow datasets (Mayer et al., CVPR 2016): FlyingThings3D, Driving, Monkaa.

The root is one subset's folder, holding the unpacked `<subset>__frames_cleanpass` (or
finalpass) and `<subset>__disparity` archives:

    frames_cleanpass/ (or frames_finalpass/)
      FlyingThings3D: TRAIN|TEST/A|B|C/NNNN/left|right/NNNN.png
      Driving:        15mm_focallength|35mm_focallength/scene_forwards|scene_backwards/
                          fast|slow/left|right/NNNN.png
      Monkaa:         <scene>/left|right/NNNN.png
    disparity/        the same tree, left/NNNN.pfm (float disparity in px, PFM rows bottom-up)

The image id is the left image's path below `frames_<pass>/` without `left/` and the
extension, its parts joined by `_` (e.g. `TRAIN_A_0000_0006`, `a_rain_of_stones_x2_0006`).
Images are 960x540. The virtual rig has f = 1050 px (35 mm lens) or 450 px (Driving's
`15mm_focallength` part) and a baseline of 1.0 scene unit, so f * B / d is not in metres
(`metric_depth=False`). There is no vehicle mask (foreground None).
"""

from __future__ import annotations

from pathlib import Path

from pipeline.datasets import base  # the checks every reader shares
from pipeline.datasets.sample import StereoSample
from pipeline.io import DataFormatError, read_pfm

SUBSETS = ("flyingthings3d", "driving", "monkaa")
FRAME_PASSES = ("cleanpass", "finalpass")

FOCAL_35MM = 1050.0  # px, all of FlyingThings3D and Monkaa, Driving's 35mm_focallength
FOCAL_15MM = 450.0  # px, Driving's 15mm_focallength
FOCAL_15MM_FOLDER = "15mm_focallength"
BASELINE = 1.0  # scene units, not metres


class SceneFlowReader(base.StereoReader):
    """One Scene Flow subset as a sequence of `StereoSample`.

    subset: "flyingthings3d", "driving" or "monkaa" (named in errors and in the expected layout).
    frames: "cleanpass" or "finalpass" (which rendering of the images).
    split: only frames below this top-level folder, e.g. "TRAIN" or "TEST" for FlyingThings3D;
        None takes all.
    ids / split_file: serve these image ids instead of all frames sorted.
    """

    def __init__(self, root, subset: str = "flyingthings3d", frames: str = "cleanpass",
                 split: str | None = None, ids=None, split_file=None):
        if subset not in SUBSETS:
            raise ValueError(f"subset must be one of {SUBSETS}, got {subset!r}")
        if frames not in FRAME_PASSES:
            raise ValueError(f"frames must be one of {FRAME_PASSES}, got {frames!r}")
        root = base.require_root(root, f"the {subset} folder (holding frames_{frames}/ and disparity/)")
        self.subset = subset
        self.frames_dir = base.require_dir(root / f"frames_{frames}", "left/ and right/ PNG folders")
        self.disparity_dir = base.require_dir(root / "disparity", "left/NNNN.pfm disparity files")
        search_dir = self.frames_dir
        if split is not None:
            search_dir = base.require_dir(self.frames_dir / split, f"the {split} part of {subset}")

        # image id -> left image path relative to frames_dir, e.g. TRAIN/A/0000/left/0006.png
        self._relative_paths: dict[str, Path] = {}
        for path in search_dir.rglob("*.png"):
            relative = path.relative_to(self.frames_dir)
            if relative.parent.name != "left":
                continue
            image_id = "_".join((*relative.parent.parent.parts, relative.stem))
            if image_id in self._relative_paths:
                other = self.left_path(image_id)
                raise DataFormatError(path, f"image id {image_id!r} also names {other}")
            self._relative_paths[image_id] = relative
        super().__init__(root, base.select_ids(list(self._relative_paths), root, ids, split_file))

        base.require_files((self._right_path(i) for i in self.ids), "right image")
        base.require_files((self._disparity_path(i) for i in self.ids), "disparity PFM")

    def left_path(self, image_id: str) -> Path:
        return self.frames_dir / self._relative_paths[image_id]

    def _right_path(self, image_id: str) -> Path:
        relative = self._relative_paths[image_id]
        return self.frames_dir / relative.parent.parent / "right" / relative.name

    def _disparity_path(self, image_id: str) -> Path:
        return self.disparity_dir / self._relative_paths[image_id].with_suffix(".pfm")

    def focal(self, image_id: str) -> float:
        is_15mm = FOCAL_15MM_FOLDER in self._relative_paths[image_id].parts
        return FOCAL_15MM if is_15mm else FOCAL_35MM

    def files(self, image_id: str) -> list[Path]:
        return [self.left_path(image_id), self._right_path(image_id), self._disparity_path(image_id)]

    def load(self, image_id: str) -> StereoSample:
        left_path, right_path, disparity_path = self.files(image_id)

        left, right = base.read_stereo_pair(left_path, right_path)
        disparity = read_pfm(disparity_path)
        if disparity.ndim != 2:
            raise DataFormatError(
                disparity_path, f"disparity PFM must be greyscale ('Pf'), got {disparity.shape}"
            )
        base.check_same_size(left, left_path, disparity, disparity_path)
        disparity, valid = base.disparity_and_valid(disparity)
        return StereoSample(
            image_id=image_id, left=left, right=right, disparity=disparity, valid=valid,
            focal=self.focal(image_id), baseline=BASELINE, foreground=None, metric_depth=False,
        )
