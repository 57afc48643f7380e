"""File formats: images, disparity PNGs, PFM, calibration files.

Every reader raises `DataFormatError` naming the file and what is wrong with it, so a user with
a broken dataset sees which file to fix. Every writer writes through pipeline.output_files
(whole or not at all; a failed write is an OutputFileError naming the file).

Images go through OpenCV as bytes (cv2.imdecode, cv2.imencode), never as a path: OpenCV takes
a path as UTF-8 text, and a folder or file name with a byte that is not UTF-8 (which Python
hands over as a surrogate character) crashes cv2.imread and cv2.imwrite with a segmentation
fault. Python reads and writes any path the OS accepts.
"""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from pipeline.errors import UserError
from pipeline.geometry import StereoCalibration
from pipeline.output_files import OutputFileError, write_bytes, write_text

# Disparity PNGs store uint16 values: disparity = value / scale, 0 = no ground truth.
KITTI_DISPARITY_SCALE = 256.0  # KITTI 2012/2015, DrivingStereo half resolution
DRIVINGSTEREO_FULL_DISPARITY_SCALE = 128.0  # DrivingStereo full resolution

# Projection-matrix keys of the left and right rectified cameras, per calibration format.
CALIB_KEYS = {
    "kitti2015": ("P_rect_02", "P_rect_03"),
    "kitti2012": ("P2", "P3"),
    "drivingstereo": ("P_rect_101", "P_rect_103"),
}


class DataFormatError(UserError, ValueError):
    """A dataset file is missing, unreadable or not in the expected format."""

    def __init__(self, path, problem: str):
        self.path = Path(path)
        super().__init__(f"{path}: {problem}")


def _require_file(path) -> Path:
    path = Path(path)
    if path.is_dir():
        raise DataFormatError(path, "is a folder, not a file; give the file's path")
    if not path.is_file():
        raise DataFormatError(path, "file not found")
    return path


# --- images ---------------------------------------------------------------------------------

def _decode_image(path, flags: int, problem: str) -> np.ndarray:
    """The image in file `path` decoded by OpenCV with `flags` (see the module docstring for
    why from its bytes); DataFormatError saying `problem` when OpenCV cannot decode it."""
    path = _require_file(path)
    try:
        data = path.read_bytes()
    except OSError as error:
        raise DataFormatError(path, f"cannot be read ({error.strerror})") from None
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flags) if data else None
    if image is None:
        raise DataFormatError(path, problem)
    return image


def _encode(image: np.ndarray, suffix: str) -> bytes:
    """`image` (in OpenCV's order: BGR, or one channel) as the bytes of a file of the format
    `suffix` names; ValueError when OpenCV cannot write it so."""
    try:
        encoded, data = cv2.imencode(suffix, np.ascontiguousarray(image))
    except cv2.error:
        encoded = False
    if not encoded:
        raise ValueError(f"OpenCV cannot write a {image.dtype} image of shape {image.shape} as "
                         f"{suffix or 'a file without a suffix'}")
    return data.tobytes()


def _write_encoded(path, image: np.ndarray) -> None:
    """Write `image` (OpenCV's order) in the format of `path`'s suffix."""
    try:
        data = _encode(image, Path(path).suffix)
    except ValueError as error:
        raise OutputFileError(path, f"{error}; give a .png name") from None
    write_bytes(path, data)


def encode_image(rgb: np.ndarray, suffix: str = ".png") -> bytes:
    """The bytes of the file `write_image` writes for an H x W x 3 uint8 RGB image."""
    return _encode(cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR), suffix)


def read_image(path) -> np.ndarray:
    """An 8-bit colour image as H x W x 3 uint8, RGB order."""
    image = _decode_image(path, cv2.IMREAD_COLOR,
                          "not a readable image (corrupt or unknown format)")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def write_image(path, rgb: np.ndarray) -> None:
    """Write an H x W x 3 uint8 RGB image (PNG gives byte-identical files for equal input)."""
    _write_encoded(path, cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))


def read_label_png(path) -> np.ndarray:
    """A single-channel label image (e.g. KITTI obj_map) as stored: uint8 or uint16."""
    labels = _decode_image(path, cv2.IMREAD_UNCHANGED, "not a readable PNG")
    if labels.ndim != 2:
        raise DataFormatError(path, f"expected a single-channel label image, got shape {labels.shape}")
    return labels


def write_label_png(path, labels: np.ndarray) -> None:
    if labels.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"label image must be uint8 or uint16, got {labels.dtype}")
    _write_encoded(path, labels)


# --- disparity PNGs -------------------------------------------------------------------------

def read_disparity_png(path, scale: float = KITTI_DISPARITY_SCALE) -> np.ndarray:
    """Disparity in px as float32 H x W; 0 where the file has no ground truth."""
    raw = _decode_image(path, cv2.IMREAD_UNCHANGED, "not a readable PNG")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DataFormatError(
            path, f"disparity PNG must be single-channel uint16, got {raw.dtype} with shape {raw.shape}"
        )
    return raw.astype(np.float32) / scale


def _disparity_raw(disparity: np.ndarray, scale: float) -> np.ndarray:
    """uint16 disparity * scale; non-finite or <= 0 values become 0 (invalid)."""
    disparity = np.asarray(disparity, dtype=np.float64)
    disparity = np.where(np.isfinite(disparity) & (disparity > 0), disparity, 0.0)
    return np.clip(np.round(disparity * scale), 0, np.iinfo(np.uint16).max).astype(np.uint16)


def encode_uint16_png(raw: np.ndarray) -> bytes:
    """A single-channel uint16 array (a disparity or depth map) as the bytes of a PNG."""
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise ValueError(f"need an H x W uint16 array, got {raw.dtype} with shape {raw.shape}")
    return _encode(raw, ".png")


def encode_disparity_png(disparity: np.ndarray, scale: float = KITTI_DISPARITY_SCALE) -> bytes:
    """The bytes of the disparity PNG `write_disparity_png` writes."""
    return encode_uint16_png(_disparity_raw(disparity, scale))


def write_disparity_png(path, disparity: np.ndarray, scale: float = KITTI_DISPARITY_SCALE) -> None:
    """Write disparity (px) as uint16 * scale; non-finite or <= 0 values become 0 (invalid)."""
    _write_encoded(path, _disparity_raw(disparity, scale))


# --- PFM (Scene Flow) -----------------------------------------------------------------------

def read_pfm(path) -> np.ndarray:
    """A PFM image as float32, H x W ('Pf') or H x W x 3 ('PF'), rows top-down.

    PFM stores rows bottom-up; a negative scale means little-endian floats.
    """
    path = _require_file(path)
    with open(path, "rb") as handle:
        header = handle.readline().rstrip()
        if header not in (b"PF", b"Pf"):
            raise DataFormatError(path, f"not a PFM file (header {header[:8]!r})")
        channels = 3 if header == b"PF" else 1
        size = re.fullmatch(rb"\s*(\d+)\s+(\d+)\s*", handle.readline())
        if size is None:
            raise DataFormatError(path, "malformed PFM size line")
        width, height = int(size.group(1)), int(size.group(2))
        try:
            scale = float(handle.readline().strip())
        except ValueError:
            raise DataFormatError(path, "malformed PFM scale line") from None
        dtype = "<f4" if scale < 0 else ">f4"
        data = np.frombuffer(handle.read(), dtype=dtype)
    expected = width * height * channels
    if data.size != expected:
        raise DataFormatError(path, f"PFM holds {data.size} values, header says {expected}")
    shape = (height, width, channels) if channels == 3 else (height, width)
    return np.flipud(data.reshape(shape)).astype(np.float32)


def encode_pfm(image: np.ndarray, little_endian: bool = True) -> bytes:
    """An H x W or H x W x 3 float image as the bytes of a PFM file (rows bottom-up)."""
    image = np.asarray(image, dtype=np.float32)
    if image.ndim == 2:
        header = b"Pf"
    elif image.ndim == 3 and image.shape[2] == 3:
        header = b"PF"
    else:
        raise ValueError(f"PFM holds H x W or H x W x 3 arrays, got shape {image.shape}")
    height, width = image.shape[:2]
    dtype = "<f4" if little_endian else ">f4"
    scale = -1.0 if little_endian else 1.0
    return (header + b"\n" + f"{width} {height}\n{scale}\n".encode()
            + np.flipud(image).astype(dtype).tobytes())


def write_pfm(path, image: np.ndarray, little_endian: bool = True) -> None:
    write_bytes(path, encode_pfm(image, little_endian))


# --- calibration ----------------------------------------------------------------------------

def _read_calib_lines(path) -> dict[str, str]:
    """The `KEY: values` lines of a calibration file as {key: values text}, in file order."""
    path = _require_file(path)
    data = path.read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise DataFormatError(
            path, f"not a text calibration file (byte {data[error.start]:#04x} at offset "
            f"{error.start} is not UTF-8 text): give the KITTI-style calib .txt file"
        ) from None
    if "\x00" in text:  # valid UTF-8 can still be binary
        raise DataFormatError(path, "not a text calibration file (it holds NUL bytes): give the "
                                    "KITTI-style calib .txt file")
    lines = {}
    for line in text.splitlines():
        key, sep, values = line.partition(":")
        if sep:
            lines[key.strip()] = values
    return lines


def _parse_calib_values(values: str) -> np.ndarray | str:
    """The numbers of one calibration line, or the first token that is not a number."""
    numbers = []
    for token in values.split():
        try:
            numbers.append(float(token))
        except ValueError:
            return token
    return np.array(numbers)


def read_calib_matrices(path) -> dict[str, np.ndarray]:
    """All numeric `KEY: v1 v2 ...` lines of a KITTI-style calibration file as flat float arrays.

    Lines with a non-numeric value (such as calib_time) are left out; `read_calibration`
    reports such a value when it is one of the keys it needs.
    """
    matrices = {}
    for key, values in _read_calib_lines(path).items():
        parsed = _parse_calib_values(values)
        if not isinstance(parsed, str):
            matrices[key] = parsed
    return matrices


def _projection_matrix(path, lines: dict[str, str], key: str) -> np.ndarray:
    """The 3x4 projection matrix of `key`; DataFormatError naming the key for any defect."""
    if key not in lines:
        raise DataFormatError(path, f"calibration key '{key}' not found (have: {sorted(lines)})")
    values = _parse_calib_values(lines[key])
    if isinstance(values, str):
        raise DataFormatError(path, f"'{key}' holds '{values}', which is not a number: "
                                    "a projection matrix is 12 numbers")
    if values.size != 12:
        raise DataFormatError(path, f"'{key}' has {values.size} values, expected 12 (3x4)")
    matrix = values.reshape(3, 4)
    bad = np.argwhere(~np.isfinite(matrix))
    if bad.size:
        row, column = (int(i) for i in bad[0])
        role = " (the focal length)" if (row, column) == (0, 0) else ""
        raise DataFormatError(path, f"'{key}' holds {matrix[row, column]} at row {row}, column "
                                    f"{column}{role}: every entry must be a finite number")
    return matrix


def read_calibration(path, left_key: str, right_key: str) -> StereoCalibration:
    """Focal length and baseline from the left/right rectified 3x4 projection matrices.

    f = P_left[0, 0]; B = (P_left[0, 3] - P_right[0, 3]) / f (P[0, 3] = -f * t_x).
    Raises DataFormatError naming the file and the key when either is not positive and finite.
    """
    lines = _read_calib_lines(path)
    left, right = (_projection_matrix(path, lines, key) for key in (left_key, right_key))
    focal = float(left[0, 0])
    if not focal > 0:
        raise DataFormatError(path, f"'{left_key}' has a non-positive focal length {focal}")
    baseline = float((left[0, 3] - right[0, 3]) / focal)
    if not (np.isfinite(baseline) and baseline > 0):
        raise DataFormatError(path, f"baseline from '{left_key}'/'{right_key}' is {baseline}, "
                                    "expected a finite value > 0")
    return StereoCalibration(focal=focal, baseline=baseline)


def write_calibration(path, calibration: StereoCalibration, left_key: str, right_key: str,
                      cx: float, cy: float) -> None:
    """Write a KITTI-style calibration file with the rectified left/right projection matrices."""
    f = calibration.focal

    def projection(tx: float) -> str:
        values = [f, 0.0, cx, tx, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
        return " ".join(f"{v:.12e}" for v in values)

    write_text(
        path, f"{left_key}: {projection(0.0)}\n{right_key}: {projection(-f * calibration.baseline)}\n"
    )


