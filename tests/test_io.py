"""Round trips of every writer/reader pair in pipeline.io, its errors, and the geometry helpers."""

import os

import cv2
import numpy as np
import pytest
import torch

from pipeline.geometry import (
    MIN_DISPARITY,
    StereoCalibration,
    depth_from_disparity,
    disparity_from_depth,
)
from pipeline.io import (
    CALIB_KEYS,
    DRIVINGSTEREO_FULL_DISPARITY_SCALE,
    KITTI_DISPARITY_SCALE,
    DataFormatError,
    read_calib_matrices,
    read_calibration,
    read_disparity_png,
    read_image,
    read_label_png,
    read_pfm,
    write_calibration,
    write_disparity_png,
    write_image,
    write_label_png,
    write_pfm,
)
from pipeline.output_files import OutputFileError

# --- images ---------------------------------------------------------------------------------


def test_image_round_trip_is_exact_and_rgb(tmp_path):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, size=(5, 7, 3), dtype=np.uint8)
    rgb[0, 0] = (255, 0, 0)  # pure red
    path = tmp_path / "sub" / "image.png"
    write_image(path, rgb)
    back = read_image(path)
    assert back.dtype == np.uint8 and back.shape == (5, 7, 3)
    np.testing.assert_array_equal(back, rgb)
    # On disk OpenCV stores BGR: the red pixel must be in the file's third channel.
    assert tuple(cv2.imread(str(path))[0, 0]) == (0, 0, 255)


def test_read_image_errors_name_the_file(tmp_path):
    with pytest.raises(DataFormatError, match="missing.png.*not found"):
        read_image(tmp_path / "missing.png")
    garbage = tmp_path / "garbage.png"
    garbage.write_bytes(b"this is not a png at all" * 10)
    with pytest.raises(DataFormatError, match="garbage.png.*not a readable image"):
        read_image(garbage)


def test_a_path_that_is_not_utf8_is_read_and_written(tmp_path):
    # b"caf\xe9": a name Linux accepts and UTF-8 does not; Python hands it over with a
    # surrogate, and cv2.imread / cv2.imwrite given it as a path crash (segmentation fault).
    folder = tmp_path / os.fsdecode(b"caf\xe9")
    rgb = np.random.default_rng(1).integers(0, 256, size=(4, 6, 3), dtype=np.uint8)
    write_image(folder / "left.png", rgb)
    np.testing.assert_array_equal(read_image(folder / "left.png"), rgb)
    disparity = np.array([[1.5, 0.0], [40.25, 3.0]], dtype=np.float32)
    write_disparity_png(folder / "disp.png", disparity)
    np.testing.assert_array_equal(read_disparity_png(folder / "disp.png"), disparity)
    labels = np.array([[0, 1], [2, 0]], dtype=np.uint8)
    write_label_png(folder / "obj_map.png", labels)
    np.testing.assert_array_equal(read_label_png(folder / "obj_map.png"), labels)
    write_pfm(folder / "disp.pfm", disparity)
    np.testing.assert_array_equal(read_pfm(folder / "disp.pfm"), disparity)
    # the files are plain PNGs that OpenCV reads from their bytes like any other
    raw = np.fromfile(os.fsencode(folder / "disp.png"), dtype=np.uint8)
    assert cv2.imdecode(raw, cv2.IMREAD_UNCHANGED).dtype == np.uint16
    with pytest.raises(DataFormatError, match="not a readable image"):
        (folder / "empty.png").write_bytes(b"")
        read_image(folder / "empty.png")


def test_an_image_name_opencv_has_no_format_for_is_one_error(tmp_path):
    with pytest.raises(OutputFileError, match=r"image\.xyz: OpenCV cannot write .* as \.xyz"):
        write_image(tmp_path / "image.xyz", np.zeros((2, 2, 3), np.uint8))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_label_png_round_trip(tmp_path, dtype):
    labels = np.arange(24, dtype=dtype).reshape(4, 6) * 3
    write_label_png(tmp_path / "labels.png", labels)
    back = read_label_png(tmp_path / "labels.png")
    assert back.dtype == dtype
    np.testing.assert_array_equal(back, labels)


def test_label_png_rejects_float_and_colour(tmp_path):
    with pytest.raises(ValueError, match="uint8 or uint16"):
        write_label_png(tmp_path / "x.png", np.zeros((2, 2), dtype=np.float32))
    write_image(tmp_path / "colour.png", np.zeros((2, 2, 3), dtype=np.uint8))
    with pytest.raises(DataFormatError, match="colour.png.*single-channel"):
        read_label_png(tmp_path / "colour.png")


# --- disparity PNGs -------------------------------------------------------------------------


@pytest.mark.parametrize("scale", [KITTI_DISPARITY_SCALE, DRIVINGSTEREO_FULL_DISPARITY_SCALE])
def test_disparity_png_round_trip_at_scale(tmp_path, scale):
    rng = np.random.default_rng(1)
    disparity = rng.uniform(0.5, 200.0, size=(6, 9)).astype(np.float32)
    disparity[0, :3] = (0.0, -4.0, np.nan)  # all three mean "no ground truth"
    disparity[1, 0] = np.inf
    path = tmp_path / "disp.png"
    write_disparity_png(path, disparity, scale=scale)

    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.ndim == 2
    back = read_disparity_png(path, scale=scale)
    assert back.dtype == np.float32
    invalid = ~(np.isfinite(disparity) & (disparity > 0))
    assert np.all(back[invalid] == 0)
    # Quantised to 1/scale px: the error is at most half a step.
    np.testing.assert_allclose(back[~invalid], disparity[~invalid], atol=0.5 / scale + 1e-6)
    np.testing.assert_array_equal(raw[~invalid], np.round(disparity[~invalid] * scale))


def test_disparity_png_scales_differ(tmp_path):
    full_scale = DRIVINGSTEREO_FULL_DISPARITY_SCALE
    write_disparity_png(tmp_path / "d.png", np.full((2, 2), 10.0), scale=full_scale)
    # Read at the wrong (KITTI) scale, DrivingStereo full-resolution values come out halved.
    halved = read_disparity_png(tmp_path / "d.png", scale=KITTI_DISPARITY_SCALE)
    np.testing.assert_allclose(halved, 5.0)


def test_disparity_png_clips_at_uint16_max(tmp_path):
    write_disparity_png(tmp_path / "d.png", np.full((1, 2), 1000.0))
    np.testing.assert_allclose(read_disparity_png(tmp_path / "d.png"), 65535 / 256.0)


def test_disparity_png_rejects_8bit_and_colour(tmp_path):
    cv2.imwrite(str(tmp_path / "eight.png"), np.full((3, 3), 7, dtype=np.uint8))
    with pytest.raises(DataFormatError, match="eight.png.*uint16.*uint8"):
        read_disparity_png(tmp_path / "eight.png")
    cv2.imwrite(str(tmp_path / "colour16.png"), np.zeros((3, 3, 3), dtype=np.uint16))
    with pytest.raises(DataFormatError, match="colour16.png.*single-channel"):
        read_disparity_png(tmp_path / "colour16.png")
    (tmp_path / "garbage.png").write_bytes(b"\x89PNG not really")
    with pytest.raises(DataFormatError, match="garbage.png.*not a readable PNG"):
        read_disparity_png(tmp_path / "garbage.png")


# --- PFM ------------------------------------------------------------------------------------


@pytest.mark.parametrize("little_endian", [True, False])
@pytest.mark.parametrize("channels", [1, 3])
def test_pfm_round_trip(tmp_path, little_endian, channels):
    rng = np.random.default_rng(2)
    shape = (4, 5) if channels == 1 else (4, 5, 3)
    image = rng.normal(size=shape).astype(np.float32)
    path = tmp_path / "image.pfm"
    write_pfm(path, image, little_endian=little_endian)
    back = read_pfm(path)
    assert back.dtype == np.float32 and back.shape == shape
    np.testing.assert_array_equal(back, image)

    # The file itself follows the format: header, scale sign = byte order, rows bottom-up.
    with open(path, "rb") as handle:
        assert handle.readline().strip() == (b"Pf" if channels == 1 else b"PF")
        assert handle.readline().split() == [b"5", b"4"]
        scale = float(handle.readline())
        assert (scale < 0) == little_endian
        first_stored_row = np.frombuffer(
            handle.read(5 * channels * 4), dtype="<f4" if little_endian else ">f4"
        )
    np.testing.assert_array_equal(first_stored_row, image[-1].reshape(-1))


def test_pfm_errors(tmp_path):
    (tmp_path / "bad_header.pfm").write_bytes(b"P6\n2 2\n255\n")
    with pytest.raises(DataFormatError, match="bad_header.pfm.*not a PFM"):
        read_pfm(tmp_path / "bad_header.pfm")
    write_pfm(tmp_path / "cut.pfm", np.ones((3, 3), dtype=np.float32))
    truncated = (tmp_path / "cut.pfm").read_bytes()[:-8]
    (tmp_path / "cut.pfm").write_bytes(truncated)
    with pytest.raises(DataFormatError, match="cut.pfm.*header says 9"):
        read_pfm(tmp_path / "cut.pfm")
    with pytest.raises(ValueError, match="H x W"):
        write_pfm(tmp_path / "x.pfm", np.zeros((2, 2, 2)))


# --- calibration ----------------------------------------------------------------------------


@pytest.mark.parametrize("keys", sorted(CALIB_KEYS.values()))
def test_calibration_round_trip(tmp_path, keys):
    calibration = StereoCalibration(focal=721.5377, baseline=0.5327)
    write_calibration(tmp_path / "calib.txt", calibration, *keys, cx=609.5, cy=172.8)
    back = read_calibration(tmp_path / "calib.txt", *keys)
    assert back.focal == pytest.approx(calibration.focal, rel=1e-9)
    assert back.baseline == pytest.approx(calibration.baseline, rel=1e-9)
    assert back.focal_baseline == pytest.approx(721.5377 * 0.5327, rel=1e-9)


def test_read_calibration_of_a_real_kitti_file(tmp_path):
    # Lines as in KITTI 2012 calib/000000.txt (non-numeric and other keys must be skipped).
    (tmp_path / "000000.txt").write_text(
        "calib_time: 09-Jan-2012 13:57:47\n"
        "P0: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 "
        "1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n"
        "P2: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 "
        "1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03\n"
        "P3: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 "
        "1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03\n"
    )
    matrices = read_calib_matrices(tmp_path / "000000.txt")
    assert set(matrices) == {"P0", "P2", "P3"}
    calibration = read_calibration(tmp_path / "000000.txt", *CALIB_KEYS["kitti2012"])
    assert calibration.focal == pytest.approx(721.5377)
    assert calibration.baseline == pytest.approx((44.85728 + 339.5242) / 721.5377)
    assert 0.53 < calibration.baseline < 0.54


def test_calibration_errors_name_file_and_key(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text("P_rect_02: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(DataFormatError, match=r"calib.txt.*'P_rect_03' not found"):
        read_calibration(path, "P_rect_02", "P_rect_03")
    path.write_text("P_rect_02: 1 2 3\nP_rect_03: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(DataFormatError, match="'P_rect_02' has 3 values, expected 12"):
        read_calibration(path, "P_rect_02", "P_rect_03")
    # Right camera on the wrong side: a negative baseline is a swapped pair of keys.
    write_calibration(path, StereoCalibration(700.0, 0.5), "P_rect_03", "P_rect_02", cx=1, cy=1)
    with pytest.raises(DataFormatError, match="baseline"):
        read_calibration(path, "P_rect_02", "P_rect_03")
    with pytest.raises(DataFormatError, match="nothere.txt.*not found"):
        read_calibration(tmp_path / "nothere.txt", "P2", "P3")


def _write_projections(path, left: str, right: str) -> None:
    path.write_text(f"calib_time: 09-Jan-2012 13:57:47\nP_rect_02: {left}\nP_rect_03: {right}\n")


LEFT = "700 0 300 0 0 700 100 0 0 0 1 0"
RIGHT = "700 0 300 -350 0 700 100 0 0 0 1 0"  # B = 350 / 700 = 0.5 m


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "NaN"])
def test_non_finite_focal_length_is_refused(tmp_path, value):
    path = tmp_path / "calib.txt"
    _write_projections(path, LEFT.replace("700", value, 1), RIGHT)
    with pytest.raises(DataFormatError, match=r"calib\.txt.*'P_rect_02' holds .*focal length.*finite"):
        read_calibration(path, "P_rect_02", "P_rect_03")


@pytest.mark.parametrize("right", [RIGHT.replace("-350", "nan"), RIGHT.replace("-350", "-inf"),
                                   RIGHT.replace("100", "inf")])
def test_non_finite_matrix_entry_is_refused(tmp_path, right):
    path = tmp_path / "calib.txt"
    _write_projections(path, LEFT, right)
    with pytest.raises(DataFormatError, match=r"calib\.txt.*'P_rect_03' holds .*(nan|inf)"):
        read_calibration(path, "P_rect_02", "P_rect_03")


def test_overflowing_baseline_is_refused(tmp_path):
    path = tmp_path / "calib.txt"
    _write_projections(path, LEFT.replace(" 300 0 ", " 300 1e308 ", 1),
                       RIGHT.replace("-350", "-1e308"))
    with pytest.raises(DataFormatError, match=r"calib\.txt.*baseline.*inf"):
        read_calibration(path, "P_rect_02", "P_rect_03")


def test_non_numeric_value_names_its_key_and_token(tmp_path):
    path = tmp_path / "calib.txt"
    _write_projections(path, LEFT, RIGHT.replace("-350", "-35O"))  # letter O for a zero
    with pytest.raises(DataFormatError, match=r"calib\.txt.*'P_rect_03' holds '-35O'.*not a number"):
        read_calibration(path, "P_rect_02", "P_rect_03")
    # a non-numeric line that is not needed (calib_time) is still fine
    _write_projections(path, LEFT, RIGHT)
    assert read_calibration(path, "P_rect_02", "P_rect_03").baseline == pytest.approx(0.5)
    assert set(read_calib_matrices(path)) == {"P_rect_02", "P_rect_03"}


def test_binary_calibration_file_names_the_file(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(DataFormatError, match=r"calib\.txt.*not a text calibration file"):
        read_calibration(path, "P_rect_02", "P_rect_03")
    with pytest.raises(DataFormatError, match=r"calib\.txt.*not a text calibration file"):
        read_calib_matrices(path)
    path.write_bytes(b"\x00" * 64)  # valid UTF-8, still not text
    with pytest.raises(DataFormatError, match=r"calib\.txt.*NUL bytes"):
        read_calibration(path, "P_rect_02", "P_rect_03")


# --- disparity <-> depth --------------------------------------------------------------------


def test_depth_disparity_numpy_round_trip_and_clamp():
    focal, baseline = 721.5, 0.54
    disparity = np.array([0.0, 1e-6, 4.8, 19.0, 77.0])
    depth = depth_from_disparity(disparity, focal, baseline)
    assert np.all(np.isfinite(depth))
    # Disparities below MIN_DISPARITY are clamped: the same (large, finite) depth.
    assert depth[0] == depth[1] == pytest.approx(focal * baseline / MIN_DISPARITY)
    np.testing.assert_allclose(depth[2:], focal * baseline / disparity[2:])
    np.testing.assert_allclose(disparity_from_depth(depth[2:], focal, baseline), disparity[2:])
    assert np.isfinite(disparity_from_depth(np.array([0.0]), focal, baseline)).all()
    assert depth_from_disparity(10.0, focal, baseline) == pytest.approx(focal * baseline / 10.0)


def test_depth_from_disparity_torch_per_image_calibration_and_gradient():
    disparity = torch.tensor([[[0.0, 2.0]], [[4.0, 8.0]]], requires_grad=True)  # (B=2, 1, 2)
    focal = torch.tensor([100.0, 200.0]).view(2, 1, 1)
    depth = depth_from_disparity(disparity, focal, 0.5)
    expected = torch.tensor([[[50.0 / MIN_DISPARITY, 25.0]], [[25.0, 12.5]]])
    torch.testing.assert_close(depth.detach(), expected)
    depth.sum().backward()
    assert torch.isfinite(disparity.grad).all()
    # d(fB/d)/dd = -fB/d^2 where unclamped; 0 where the clamp holds d = 0.
    torch.testing.assert_close(
        disparity.grad, torch.tensor([[[0.0, -50.0 / 4.0]], [[-100.0 / 16.0, -100.0 / 64.0]]])
    )
    back = disparity_from_depth(depth.detach()[:, :, 1:], focal, 0.5)
    torch.testing.assert_close(back, disparity.detach()[:, :, 1:])


def test_stereo_calibration_focal_baseline():
    assert StereoCalibration(focal=720.0, baseline=0.54).focal_baseline == pytest.approx(388.8)


def test_a_folder_given_as_an_image_is_named_as_a_folder(tmp_path):
    with pytest.raises(DataFormatError, match="is a folder, not a file"):
        read_image(tmp_path)
    with pytest.raises(DataFormatError, match="file not found"):
        read_image(tmp_path / "missing.png")
