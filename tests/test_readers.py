"""Every reader on tiny fixtures written with pipeline.io in its dataset's real layout."""

import cv2
import numpy as np
import pytest

from pipeline.datasets import (
    DrivingStereoReader,
    Kitti2012Reader,
    Kitti2015Reader,
    SceneFlowReader,
    StereoSample,
    make_reader,
)
from pipeline.datasets.splits import (
    read_split,
    split_path,
    write_split,
)
from pipeline.geometry import StereoCalibration
from pipeline.io import (
    CALIB_KEYS,
    DRIVINGSTEREO_FULL_DISPARITY_SCALE,
    DataFormatError,
    write_calibration,
    write_disparity_png,
    write_image,
    write_label_png,
    write_pfm,
)

HEIGHT, WIDTH = 6, 10


def _pair(seed: int, height=HEIGHT, width=WIDTH):
    rng = np.random.default_rng(seed)
    left = rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8)
    right = rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8)
    # Quarter-pixel disparities (exact at scale 256 and 128) with a band of no ground truth.
    disparity = rng.integers(4, 400, size=(height, width)).astype(np.float32) / 4.0
    disparity[0] = 0.0
    return left, right, disparity


# --- fixture writers (real layouts) ---------------------------------------------------------


def write_kitti2015(root, frames=(0, 1, 2), object_map=True, focal=721.5377, baseline=0.5327):
    truth = {}
    for frame in frames:
        image_id = f"{frame:06d}_10"
        left, right, disparity = _pair(frame)
        write_image(root / "image_2" / f"{image_id}.png", left)
        write_image(root / "image_3" / f"{image_id}.png", right)
        # The _11 frame (next time step) has no ground truth and must not become an id.
        write_image(root / "image_2" / f"{frame:06d}_11.png", left)
        write_disparity_png(root / "disp_occ_0" / f"{image_id}.png", disparity)
        non_occluded = disparity.copy()
        non_occluded[:, :2] = 0.0
        write_disparity_png(root / "disp_noc_0" / f"{image_id}.png", non_occluded)
        labels = np.zeros((HEIGHT, WIDTH), dtype=np.uint8)
        labels[2:4, 3:7] = 1
        labels[4:, 8:] = 2
        if object_map:
            write_label_png(root / "obj_map" / f"{image_id}.png", labels)
        calib = root / "calib_cam_to_cam" / f"{frame:06d}.txt"
        write_calibration(calib, StereoCalibration(focal, baseline), *CALIB_KEYS["kitti2015"],
                          cx=WIDTH / 2, cy=HEIGHT / 2)
        # Real files hold more entries, some non-numeric.
        calib.write_text("calib_time: 09-Jan-2012 13:57:47\nS_rect_02: 1.242e+03 3.75e+02\n"
                         + calib.read_text())
        truth[image_id] = (left, right, disparity, non_occluded, labels > 0)
    return truth


def write_kitti2012(root, frames=(3, 4)):
    truth = {}
    for frame in frames:
        image_id = f"{frame:06d}_10"
        left, right, disparity = _pair(frame)
        write_image(root / "colored_0" / f"{image_id}.png", left)
        write_image(root / "colored_1" / f"{image_id}.png", right)
        write_disparity_png(root / "disp_occ" / f"{image_id}.png", disparity)
        write_disparity_png(root / "disp_noc" / f"{image_id}.png", disparity * (disparity < 50))
        write_calibration(root / "calib" / f"{frame:06d}.txt", StereoCalibration(707.0, 0.54),
                          *CALIB_KEYS["kitti2012"], cx=5.0, cy=3.0)
        truth[image_id] = (left, right, disparity)
    return truth


DS_SEQUENCES = {"2018-07-11-14-48-52": ("2018-07-11-15-09-57-577", "2018-07-11-15-09-57-677"),
                "2018-08-01-11-13-14": ("2018-08-01-11-13-14-900",)}


def write_drivingstereo_calib(path, focal, baseline, with_translation=True):
    left_key, right_key = CALIB_KEYS["drivingstereo"]
    if with_translation:
        # As public loaders report for the half-image files: the projection's t_x is that of
        # the full-resolution rig (twice the half-resolution f * B); T_103 holds the baseline.
        doubled = StereoCalibration(focal, 2 * baseline)
        write_calibration(path, doubled, left_key, right_key, cx=440, cy=200)
        path.write_text(path.read_text() + f"T_101: 0 0 0\nT_103: {-baseline} 0.001 0\n")
    else:
        write_calibration(path, StereoCalibration(focal, baseline), left_key, right_key, 440, 200)


def write_drivingstereo_train(root, focal=1003.556, baseline=0.5446):
    """Training archive: train-*/<sequence>/<frame>, half resolution, calib/half-image-calib."""
    truth = {}
    for seed, (sequence, stamps) in enumerate(DS_SEQUENCES.items()):
        write_drivingstereo_calib(root / "calib" / "half-image-calib" / f"{sequence}.txt",
                                  focal, baseline)
        for index, stamp in enumerate(stamps):
            frame = f"{sequence}_{stamp}"
            left, right, disparity = _pair(10 * seed + index)
            # JPEG is lossy; the readers must pass the decoded pixels through unchanged.
            cv2.imwrite(str(_mkdir(root / "train-left-image" / sequence) / f"{frame}.jpg"), left)
            cv2.imwrite(str(_mkdir(root / "train-right-image" / sequence) / f"{frame}.jpg"), right)
            write_disparity_png(root / "train-disparity-map" / sequence / f"{frame}.png", disparity)
            truth[frame] = disparity
    return truth


def _mkdir(path):
    path.mkdir(parents=True, exist_ok=True)
    return path


def write_sceneflow_frame(root, relative_dir, number, seed, frames="cleanpass"):
    left, right, disparity = _pair(seed)
    base = root / f"frames_{frames}" / relative_dir
    write_image(base / "left" / f"{number:04d}.png", left)
    write_image(base / "right" / f"{number:04d}.png", right)
    disparity[0, 0] = np.nan  # must count as invalid
    write_pfm(root / "disparity" / relative_dir / "left" / f"{number:04d}.pfm", disparity)
    return left, right, disparity


# --- KITTI 2015 -----------------------------------------------------------------------------


def test_kitti2015_reads_the_real_layout(tmp_path):
    truth = write_kitti2015(tmp_path)
    reader = make_reader("kitti2015", tmp_path)
    assert isinstance(reader, Kitti2015Reader)
    assert reader.ids == ["000000_10", "000001_10", "000002_10"]  # no _11 frames
    assert len(reader) == 3
    assert reader.left_path("000001_10") == tmp_path / "image_2" / "000001_10.png"

    sample = reader[1]
    assert isinstance(sample, StereoSample) and sample.image_id == "000001_10"
    left, right, disparity, _, foreground = truth["000001_10"]
    np.testing.assert_array_equal(sample.left, left)
    np.testing.assert_array_equal(sample.right, right)
    assert sample.disparity.dtype == np.float32 and sample.disparity.shape == (HEIGHT, WIDTH)
    np.testing.assert_array_equal(sample.disparity, disparity)
    np.testing.assert_array_equal(sample.valid, disparity > 0)
    assert sample.valid.dtype == bool and not sample.valid[0].any()
    np.testing.assert_array_equal(sample.foreground, foreground)
    assert sample.foreground.dtype == bool
    assert sample.focal == pytest.approx(721.5377)
    assert sample.baseline == pytest.approx(0.5327)
    assert sample.metric_depth is True


def test_kitti2015_non_occluded_and_no_object_map(tmp_path):
    truth = write_kitti2015(tmp_path, frames=(5,), object_map=False)
    sample = make_reader("kitti2015", tmp_path, occluded=False)[0]
    np.testing.assert_array_equal(sample.disparity, truth["000005_10"][3])
    assert not sample.valid[:, :2].any()
    assert sample.foreground is None


def test_kitti2015_ids_and_split_file_keep_their_order(tmp_path):
    write_kitti2015(tmp_path)
    reader = make_reader("kitti2015", tmp_path, ids=["000002_10", "000000_10"])
    assert reader.ids == ["000002_10", "000000_10"]
    assert reader[0].image_id == "000002_10"
    split = tmp_path / "split.txt"
    write_split(split, ["000001_10", "000000_10"], header="two frames\nfor a test")
    assert make_reader("kitti2015", tmp_path, split_file=split).ids == ["000001_10", "000000_10"]


def test_split_file_naming_a_missing_id_fails(tmp_path):
    write_kitti2015(tmp_path / "training")
    split = tmp_path / "split.txt"
    split.write_text("# header\n000000_10\n000199_10\n")
    with pytest.raises(DataFormatError, match=r"split.txt.*000199_10"):
        make_reader("kitti2015", tmp_path / "training", split_file=split)
    with pytest.raises(DataFormatError, match="000042_10"):
        make_reader("kitti2015", tmp_path / "training", ids=["000042_10"])


def test_missing_root_names_the_folder(tmp_path):
    for kind in ("kitti2015", "kitti2012", "drivingstereo", "sceneflow"):
        with pytest.raises(DataFormatError, match=r"nowhere.*dataset root not found"):
            make_reader(kind, tmp_path / "nowhere")


def test_missing_folder_and_missing_file_of_one_id(tmp_path):
    write_kitti2015(tmp_path)
    (tmp_path / "image_3" / "000001_10.png").unlink()
    with pytest.raises(DataFormatError, match=r"image_3/000001_10.png.*right image not found"):
        make_reader("kitti2015", tmp_path)
    # Serving only the complete frames works.
    assert len(make_reader("kitti2015", tmp_path, ids=["000000_10", "000002_10"])) == 2

    (tmp_path / "disp_occ_0" / "000002_10.png").unlink()
    with pytest.raises(DataFormatError, match=r"disp_occ_0/000002_10.png.*disparity PNG not found"):
        make_reader("kitti2015", tmp_path, ids=["000000_10", "000002_10"])

    for child in (tmp_path / "disp_noc_0").iterdir():
        child.unlink()
    (tmp_path / "disp_noc_0").rmdir()
    with pytest.raises(DataFormatError, match=r"disp_noc_0.*folder not found"):
        make_reader("kitti2015", tmp_path, occluded=False)


def test_left_and_right_of_different_sizes(tmp_path):
    write_kitti2015(tmp_path, frames=(0,))
    write_image(tmp_path / "image_3" / "000000_10.png", np.zeros((HEIGHT, WIDTH + 2, 3), np.uint8))
    with pytest.raises(DataFormatError, match=r"image_3/000000_10.png.*6x12 differs from 6x10"):
        make_reader("kitti2015", tmp_path)[0]


def test_disparity_of_another_size(tmp_path):
    write_kitti2015(tmp_path, frames=(0,))
    write_disparity_png(tmp_path / "disp_occ_0" / "000000_10.png", np.ones((HEIGHT - 1, WIDTH)))
    with pytest.raises(DataFormatError, match=r"disp_occ_0/000000_10.png.*differs"):
        make_reader("kitti2015", tmp_path)[0]


def test_unreadable_png(tmp_path):
    write_kitti2015(tmp_path, frames=(0,))
    (tmp_path / "image_2" / "000000_10.png").write_bytes(b"\x00garbage bytes, not an image" * 4)
    with pytest.raises(DataFormatError, match=r"image_2/000000_10.png.*not a readable image"):
        make_reader("kitti2015", tmp_path)[0]


def test_disparity_png_that_is_not_uint16(tmp_path):
    write_kitti2015(tmp_path, frames=(0,))
    eight_bit = np.full((HEIGHT, WIDTH), 9, np.uint8)
    cv2.imwrite(str(tmp_path / "disp_occ_0" / "000000_10.png"), eight_bit)
    with pytest.raises(DataFormatError, match=r"disp_occ_0/000000_10.png.*uint16, got uint8"):
        make_reader("kitti2015", tmp_path)[0]


def test_calib_file_without_the_needed_keys(tmp_path):
    write_kitti2015(tmp_path, frames=(0,))
    (tmp_path / "calib_cam_to_cam" / "000000.txt").write_text("P2: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(DataFormatError, match=r"000000.txt.*'P_rect_02' not found"):
        make_reader("kitti2015", tmp_path)[0]


def test_make_reader_rejects_unknown_kind_and_option(tmp_path):
    write_kitti2015(tmp_path, frames=(0,))
    with pytest.raises(ValueError, match="unknown dataset kind 'kitti'"):
        make_reader("kitti", tmp_path)
    with pytest.raises(ValueError, match=r"no option\(s\) \['occluded_only'\]"):
        make_reader("kitti2015", tmp_path, occluded_only=True)


# --- KITTI 2012 -----------------------------------------------------------------------------


def test_kitti2012_reads_the_real_layout(tmp_path):
    truth = write_kitti2012(tmp_path)
    reader = make_reader("kitti2012", tmp_path)
    assert isinstance(reader, Kitti2012Reader)
    assert reader.ids == ["000003_10", "000004_10"]
    assert reader.left_path("000004_10") == tmp_path / "colored_0" / "000004_10.png"
    sample = reader[1]
    left, right, disparity = truth["000004_10"]
    np.testing.assert_array_equal(sample.left, left)
    np.testing.assert_array_equal(sample.right, right)
    np.testing.assert_array_equal(sample.disparity, disparity)
    assert sample.foreground is None
    assert (sample.focal, sample.baseline) == pytest.approx((707.0, 0.54))
    noc = make_reader("kitti2012", tmp_path, occluded=False)[1]
    np.testing.assert_array_equal(noc.valid, (disparity > 0) & (disparity < 50))


# --- DrivingStereo --------------------------------------------------------------------------


def test_drivingstereo_half_resolution_training_archive(tmp_path):
    truth = write_drivingstereo_train(tmp_path)
    reader = make_reader("drivingstereo", tmp_path)
    assert isinstance(reader, DrivingStereoReader)
    assert reader.ids == sorted(truth)
    frame = "2018-08-01-11-13-14_2018-08-01-11-13-14-900"
    assert reader.left_path(frame) == (
        tmp_path / "train-left-image" / "2018-08-01-11-13-14" / f"{frame}.jpg"
    )
    sample = reader[reader.ids.index(frame)]
    assert sample.left.shape == (HEIGHT, WIDTH, 3) and sample.left.dtype == np.uint8
    np.testing.assert_array_equal(sample.left, cv2.imread(str(reader.left_path(frame)))[..., ::-1])
    np.testing.assert_array_equal(sample.disparity, truth[frame])  # uint16 / 256
    np.testing.assert_array_equal(sample.valid, truth[frame] > 0)
    assert sample.foreground is None
    assert sample.focal == pytest.approx(1003.556)
    # The baseline comes from T_103, not from the (doubled) projection t_x.
    assert sample.baseline == pytest.approx(np.hypot(0.5446, 0.001))


def test_drivingstereo_full_resolution_test_archive(tmp_path):
    left, right, disparity = _pair(7)
    frame = "2018-10-11-16-03-19_2018-10-11-16-04-00-100"
    left_dir = _mkdir(tmp_path / "test-left-image" / "left-image-full-size")
    right_dir = _mkdir(tmp_path / "test-right-image" / "right-image-full-size")
    cv2.imwrite(str(left_dir / f"{frame}.jpg"), left)
    cv2.imwrite(str(right_dir / f"{frame}.jpg"), right)
    disparity_dir = tmp_path / "test-disparity-map" / "disparity-map-full-size"
    write_disparity_png(disparity_dir / f"{frame}.png", disparity,
                        scale=DRIVINGSTEREO_FULL_DISPARITY_SCALE)
    # An (empty) half-size folder next to it must not be read at full resolution.
    _mkdir(tmp_path / "test-left-image" / "left-image-half-size")
    calib_dir = tmp_path / "calib_test" / "full-image-calib"
    write_drivingstereo_calib(calib_dir / "2018-10-11-16-03-19.txt", 2007.1, 0.5449,
                              with_translation=False)
    reader = make_reader("drivingstereo", tmp_path, resolution="full", split="test",
                         calib_dir=calib_dir)
    assert reader.ids == [frame]
    sample = reader[0]
    np.testing.assert_array_equal(sample.disparity, disparity)  # uint16 / 128
    assert (sample.focal, sample.baseline) == pytest.approx((2007.1, 0.5449))

    # Read at half resolution the same folder layout has no frames at all.
    with pytest.raises(DataFormatError, match="no images"):
        make_reader("drivingstereo", tmp_path, resolution="half", split="test", calib_dir=calib_dir)


def test_drivingstereo_missing_disparity_and_calibration(tmp_path):
    write_drivingstereo_train(tmp_path)
    (tmp_path / "calib" / "half-image-calib" / "2018-08-01-11-13-14.txt").unlink()
    with pytest.raises(DataFormatError, match=r"2018-08-01-11-13-14.txt.*calibration file not"):
        make_reader("drivingstereo", tmp_path)
    sequence = "2018-07-11-14-48-52"
    ids = [f"{sequence}_{stamp}" for stamp in DS_SEQUENCES[sequence]]
    assert len(make_reader("drivingstereo", tmp_path, ids=ids)) == 2
    (tmp_path / "train-disparity-map" / sequence / f"{ids[1]}.png").unlink()
    with pytest.raises(DataFormatError, match=rf"{ids[1]}.png.*disparity PNG not found"):
        make_reader("drivingstereo", tmp_path, ids=ids)
    with pytest.raises(ValueError, match="resolution"):
        make_reader("drivingstereo", tmp_path, resolution="quarter")


# --- Scene Flow -----------------------------------------------------------------------------


def test_sceneflow_flyingthings3d(tmp_path):
    left, right, disparity = write_sceneflow_frame(tmp_path, "TRAIN/A/0000", 6, seed=1)
    write_sceneflow_frame(tmp_path, "TRAIN/B/0001", 7, seed=2)
    write_sceneflow_frame(tmp_path, "TEST/A/0000", 6, seed=3)
    reader = make_reader("sceneflow", tmp_path, subset="flyingthings3d")
    assert isinstance(reader, SceneFlowReader)
    assert reader.ids == ["TEST_A_0000_0006", "TRAIN_A_0000_0006", "TRAIN_B_0001_0007"]
    assert reader.left_path("TRAIN_A_0000_0006") == (
        tmp_path / "frames_cleanpass" / "TRAIN" / "A" / "0000" / "left" / "0006.png"
    )
    sample = reader[1]
    np.testing.assert_array_equal(sample.left, left)
    np.testing.assert_array_equal(sample.right, right)
    expected = np.nan_to_num(disparity, nan=0.0)
    np.testing.assert_array_equal(sample.disparity, expected)
    np.testing.assert_array_equal(sample.valid, expected > 0)
    assert not sample.valid[0, 0]  # NaN in the PFM
    assert sample.focal == 1050.0 and sample.baseline == 1.0
    assert sample.metric_depth is False and sample.foreground is None

    train = make_reader("sceneflow", tmp_path, split="TRAIN")
    assert train.ids == ["TRAIN_A_0000_0006", "TRAIN_B_0001_0007"]


def test_sceneflow_driving_focal_lengths_and_finalpass(tmp_path):
    for seed, part in enumerate(("15mm_focallength/scene_forwards/fast",
                                 "35mm_focallength/scene_backwards/slow")):
        write_sceneflow_frame(tmp_path, part, 1, seed, frames="finalpass")
    reader = make_reader("sceneflow", tmp_path, subset="driving", frames="finalpass")
    focal = {sample.image_id: sample.focal for sample in reader}
    assert focal == {"15mm_focallength_scene_forwards_fast_0001": 450.0,
                     "35mm_focallength_scene_backwards_slow_0001": 1050.0}
    with pytest.raises(DataFormatError, match="frames_cleanpass.*folder not found"):
        make_reader("sceneflow", tmp_path, subset="driving")


def test_sceneflow_monkaa_missing_right_and_bad_pfm(tmp_path):
    write_sceneflow_frame(tmp_path, "a_rain_of_stones_x2", 0, 6)
    write_sceneflow_frame(tmp_path, "a_rain_of_stones_x2", 1, 7)
    reader = make_reader("sceneflow", tmp_path, subset="monkaa")
    assert reader.ids == ["a_rain_of_stones_x2_0000", "a_rain_of_stones_x2_0001"]
    (tmp_path / "disparity" / "a_rain_of_stones_x2" / "left" / "0001.pfm").write_bytes(b"P5\n")
    with pytest.raises(DataFormatError, match=r"0001.pfm.*not a PFM"):
        reader[1]
    write_pfm(tmp_path / "disparity" / "a_rain_of_stones_x2" / "left" / "0001.pfm",
              np.zeros((HEIGHT, WIDTH, 3)))
    with pytest.raises(DataFormatError, match=r"0001.pfm.*greyscale"):
        reader[1]
    (tmp_path / "frames_cleanpass" / "a_rain_of_stones_x2" / "right" / "0000.png").unlink()
    with pytest.raises(DataFormatError, match=r"right/0000.png.*right image not found"):
        make_reader("sceneflow", tmp_path, subset="monkaa")


# --- split lists ----------------------------------------------------------------------------


def test_shipped_kitti2015_split_files():
    train_ids = read_split(split_path("kitti2015_train"))
    val_ids = read_split(split_path("kitti2015_val"))
    assert len(train_ids) == 160 and len(val_ids) == 40
    assert train_ids[0] == "000000_10" and train_ids[-1] == "000159_10"
    assert val_ids[0] == "000160_10" and val_ids[-1] == "000199_10"
    assert not set(train_ids) & set(val_ids)
    frames = [f"{frame:06d}_10" for frame in range(200)]  # the rule the headers state
    assert (train_ids, val_ids) == (frames[:160], frames[160:])
    assert split_path("kitti2015_val").read_text().startswith("# ")  # documented header


def test_shipped_lambda_tuning_split_partitions_the_training_split():
    train_ids = read_split(split_path("kitti2015_train"))
    tune_train = read_split(split_path("kitti2015_tune_train"))
    tune = read_split(split_path("kitti2015_tune"))
    assert len(tune_train) == 128 and len(tune) == 32
    assert tune == train_ids[4::5]  # the rule the headers state: every fifth training frame
    assert sorted(tune_train + tune) == train_ids
    assert not set(tune) & set(read_split(split_path("kitti2015_val")))


def test_split_file_format(tmp_path):
    path = tmp_path / "list.txt"
    write_split(path, ["b_10", "a_10"], header="why these two")
    assert path.read_text() == "# why these two\nb_10\na_10\n"
    path.write_text("# comment\n\n  b_10  # trailing comment\na_10\n")
    assert read_split(path) == ["b_10", "a_10"]
    path.write_text("a_10\na_10\n")
    with pytest.raises(DataFormatError, match="line 2.*listed twice"):
        read_split(path)
    path.write_text("a_10 b_10\n")
    with pytest.raises(DataFormatError, match="line 1.*one image id"):
        read_split(path)
    with pytest.raises(DataFormatError, match="missing.txt.*not found"):
        read_split(tmp_path / "missing.txt")
    with pytest.raises(DataFormatError, match="no such split"):
        split_path("kitti2015_test")
    with pytest.raises(ValueError, match="cannot be written"):
        write_split(path, ["has space"])


@pytest.mark.parametrize("line, key", [("T_103: nan 0 0", "T_101'/'T_103"),
                                       ("T_103: inf 0 0", "T_101'/'T_103")])
def test_drivingstereo_non_finite_baseline_names_the_file_and_keys(tmp_path, line, key):
    from pipeline.datasets.drivingstereo import read_drivingstereo_calibration

    path = tmp_path / "seq.txt"
    write_drivingstereo_calib(path, 1003.556, 0.5446)
    path.write_text(path.read_text().replace("T_103: -0.5446 0.001 0", line))
    with pytest.raises(DataFormatError, match=rf"{path}.*'{key}' is (nan|inf)"):
        read_drivingstereo_calibration(path)


def test_drivingstereo_non_finite_focal_names_the_file_and_key(tmp_path):
    from pipeline.datasets.drivingstereo import read_drivingstereo_calibration

    path = tmp_path / "seq.txt"
    write_drivingstereo_calib(path, float("nan"), 0.5446)
    with pytest.raises(DataFormatError, match=rf"{path}.*'P_rect_101'"):
        read_drivingstereo_calibration(path)
