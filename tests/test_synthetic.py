"""The synthetic benchmark: KITTI 2015 layout, exact ground truth, determinism."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from output_failure_helpers import read_only_folder
from process_helpers import kill_once_exists

from pipeline.classes import VEHICLE_CLASSES
from pipeline.cli import main as lrstereo
from pipeline.config_dicts import ConfigError
from pipeline.datasets import make_reader
from pipeline.datasets.synthetic import (
    SynthConfig,
    SynthConfigError,
    image_id,
    make_scene,
    render_dataset,
    render_example,
    scan_line_rows,
)
from pipeline.errors import UserError
from pipeline.geometry import depth_from_disparity
from pipeline.io import (
    CALIB_KEYS,
    read_calibration,
    read_disparity_png,
    read_image,
    read_label_png,
)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "stages"))
import synth as synth_stage  # the synth stage: params.yaml's synth section into SynthConfigs

# Tiny but keeps KITTI's f * B = 389 px*m.
CONFIG = SynthConfig(num_images=3, seed=5, height=64, width=160, focal=180.0, baseline=2.16)
FOLDERS = ("image_2", "image_3", "disp_occ_0", "disp_noc_0", "obj_map", "annotations",
           "calib_cam_to_cam")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    render_dataset(root, CONFIG, progress=False)
    return root


@pytest.fixture(scope="module")
def renders():
    return [render_example(CONFIG, index) for index in range(CONFIG.num_images)]


def _files(root):
    return {path.relative_to(root): path.read_bytes() for path in sorted(root.rglob("*")) if path.is_file()}


def test_layout_and_formats(dataset):
    ids = [image_id(i) for i in range(CONFIG.num_images)]
    assert ids == ["000000_10", "000001_10", "000002_10"]
    assert sorted(path.name for path in dataset.iterdir()) == sorted(FOLDERS)
    for name in ids:
        left = read_image(dataset / "image_2" / f"{name}.png")
        right = read_image(dataset / "image_3" / f"{name}.png")
        assert left.shape == right.shape == (64, 160, 3) and left.dtype == np.uint8
        assert not np.array_equal(left, right)
        for folder in ("disp_occ_0", "disp_noc_0"):
            disparity = read_disparity_png(dataset / folder / f"{name}.png")
            assert disparity.shape == (64, 160) and disparity.max() > 0
        obj_map = read_label_png(dataset / "obj_map" / f"{name}.png")
        assert obj_map.dtype == np.uint8 and obj_map.shape == (64, 160)
        assert (dataset / "calib_cam_to_cam" / f"{name.split('_')[0]}.txt").is_file()

    reader = make_reader("kitti2015", dataset)
    assert reader.ids == ids
    sample = reader[1]
    assert sample.foreground is not None and sample.foreground.any()
    assert sample.valid.mean() > 0.9  # dense ground truth: everything but the sky


def test_calibration_round_trip(dataset):
    left_key, right_key = CALIB_KEYS["kitti2015"]
    calibration = read_calibration(dataset / "calib_cam_to_cam" / "000002.txt", left_key, right_key)
    assert calibration.focal == pytest.approx(180.0, abs=1e-9)
    assert calibration.baseline == pytest.approx(2.16, abs=1e-9)


def test_same_config_gives_byte_identical_files(dataset, tmp_path):
    # A second render, in two worker processes, must write exactly the same bytes.
    render_dataset(tmp_path, CONFIG, progress=False, workers=2)
    first, second = _files(dataset), _files(tmp_path)
    assert list(first) == list(second)
    assert all(first[name] == second[name] for name in first)
    # And another seed gives another scene.
    other = render_example(SynthConfig(num_images=1, seed=6, height=64, width=160, focal=180.0,
                                       baseline=2.16), 0)
    assert not np.array_equal(other.left, read_image(dataset / "image_2" / "000000_10.png"))


def _warp_right_to_left(right, disparity):
    """Left pixel (r, x) sampled from the right image at (r, x - d), linear in x."""
    height, width = disparity.shape
    columns = np.arange(width)[None, :] - disparity
    low = np.floor(columns).astype(int)
    weight = (columns - low)[..., None]
    rows = np.arange(height)[:, None]
    right = right.astype(np.float64)
    return (right[rows, np.clip(low, 0, width - 1)] * (1 - weight)
            + right[rows, np.clip(low + 1, 0, width - 1)] * weight)


def test_warping_right_by_gt_disparity_reproduces_left(dataset):
    for name in ("000000_10", "000001_10", "000002_10"):
        left = read_image(dataset / "image_2" / f"{name}.png").astype(np.float64)
        right = read_image(dataset / "image_3" / f"{name}.png")
        disparity = read_disparity_png(dataset / "disp_noc_0" / f"{name}.png")
        seen = disparity > 0
        error = np.abs(_warp_right_to_left(right, disparity) - left).mean(axis=2)[seen]
        # Sensor noise (std 1.5 per view) and depth edges aside, the views agree.
        assert np.median(error) < 2.5
        assert np.mean(error < 6.0) > 0.9
        # A disparity 3 px off does not: the texture is what makes the test meaningful.
        shifted = np.where(seen, disparity + 3.0, 0.0)
        wrong = np.abs(_warp_right_to_left(right, shifted) - left).mean(axis=2)[seen]
        assert wrong.mean() > 3 * error.mean()


def test_depth_from_gt_disparity_is_the_renderers_depth(dataset, renders):
    for index, pair in enumerate(renders):
        disparity = read_disparity_png(dataset / "disp_occ_0" / f"{image_id(index)}.png")
        valid = disparity > 0
        # Dense: ground truth on every pixel that is not sky.
        assert np.array_equal(valid, np.isfinite(pair.depth_left))
        depth = depth_from_disparity(disparity[valid].astype(np.float64), CONFIG.focal, CONFIG.baseline)
        true_depth = pair.depth_left[valid]
        # The PNG stores disparity to 1/256 px: depth is exact up to that rounding.
        true_disparity = CONFIG.focal * CONFIG.baseline / true_depth
        bound = (0.5 / 256 + 1e-6) / true_disparity
        assert np.all(np.abs(depth - true_depth) / true_depth <= bound * 1.01)


def test_noc_is_occ_minus_occluded_and_out_of_frame(dataset, renders):
    for index, pair in enumerate(renders):
        name = image_id(index)
        occ = read_disparity_png(dataset / "disp_occ_0" / f"{name}.png")
        noc = read_disparity_png(dataset / "disp_noc_0" / f"{name}.png")
        assert np.array_equal(noc[noc > 0], occ[noc > 0])
        dropped = (occ > 0) & (noc == 0)
        assert dropped.any()
        # Every kept pixel lands inside the right frame; pixels leaving it were dropped.
        right_column = np.arange(CONFIG.width)[None, :] - occ
        assert np.all(right_column[noc > 0] >= -0.5)
        assert np.all(dropped[right_column < -0.5])
        # A kept pixel's match in the right view lies at the same depth (within a pixel).
        rows, cols = np.nonzero(noc > 0)
        match = np.clip(np.round(right_column[rows, cols]).astype(int), 0, CONFIG.width - 1)
        neighbours = np.stack([pair.depth_right[rows, np.clip(match + k, 0, CONFIG.width - 1)]
                               for k in (-1, 0, 1)])
        closest = np.min(np.abs(neighbours - pair.depth_left[rows, cols]), axis=0)
        assert np.mean(closest / pair.depth_left[rows, cols] < 0.05) > 0.99


def test_obj_map_and_annotations_agree(dataset, renders):
    for index, pair in enumerate(renders):
        name = image_id(index)
        obj_map = read_label_png(dataset / "obj_map" / f"{name}.png")
        annotation = json.loads((dataset / "annotations" / f"{name}.json").read_text())
        assert annotation["image_id"] == name
        assert (annotation["height"], annotation["width"]) == (64, 160)
        ids = [instance["id"] for instance in annotation["instances"]]
        assert ids == sorted(set(np.unique(obj_map[obj_map > 0]).tolist()))
        assert ids == list(range(1, len(ids) + 1))
        for instance in annotation["instances"]:
            assert instance["class"] in VEHICLE_CLASSES
            rows, cols = np.nonzero(obj_map == instance["id"])
            assert instance["box"] == [cols.min(), rows.min(), cols.max() + 1, rows.max() + 1]
        # Foreground is exactly the renderer's vehicle pixels.
        assert np.array_equal(obj_map > 0, pair.vehicle_left > 0)


def test_far_content_exists(dataset, renders):
    far_vehicle = False
    for index, pair in enumerate(renders):
        valid = np.isfinite(pair.depth_left)
        assert np.count_nonzero(valid & (pair.depth_left > 40) & (pair.depth_left <= 80)) > 50
        far_vehicle |= bool(np.any((pair.vehicle_left > 0) & (pair.depth_left > 20)))
    assert far_vehicle
    distances = [make_scene(SynthConfig(), i).vehicle_footprints[:, 2] for i in range(10)]
    assert np.concatenate(distances).max() > 60


def test_sparse_ground_truth_on_scan_lines_only(tmp_path):
    config = SynthConfig(num_images=1, seed=5, height=64, width=160, focal=180.0, baseline=2.16,
                         sparse=True, sparse_density=0.25)
    render_dataset(tmp_path, config, progress=False)
    occ = read_disparity_png(tmp_path / "disp_occ_0" / "000000_10.png")
    noc = read_disparity_png(tmp_path / "disp_noc_0" / "000000_10.png")
    rows_with_truth = np.nonzero((occ > 0).any(axis=1))[0]
    lines = scan_line_rows(config, 0)
    assert set(rows_with_truth) <= set(lines) and len(lines) == 16
    assert np.all(noc[occ == 0] == 0)
    # The scan lines carry the same values as a dense render would.
    dense = render_example(config, 0)
    expected = config.focal * config.baseline / dense.depth_left[lines]
    finite = np.isfinite(expected)
    assert np.allclose(occ[lines][finite], expected[finite], atol=1 / 256)


@pytest.mark.parametrize(("field", "value", "wanted"), [
    ("num_images", 0, "a whole number >= 1"),
    ("num_images", 2.0, "a whole number >= 1"),
    ("seed", -1, "a whole number >= 0"),
    ("height", 0, "a whole number >= 1 px"),
    ("width", True, "a whole number >= 1 px"),
    ("focal", float("nan"), "a finite number > 0 px"),
    ("focal", 0, "a finite number > 0 px"),
    ("baseline", -1.0, "a finite number > 0 m"),
    ("baseline", float("inf"), "a finite number > 0 m"),
    ("camera_height", 0.0, "a finite number > 0 m"),
    ("horizon_fraction", 1.0, "a finite number > 0 and < 1"),
    ("sparse", "yes", "true or false"),
    ("sparse_density", 0.0, "a finite number > 0 and <= 1"),
    ("vehicle_count", (5, 2), "a whole number from 5 to 255"),
    ("vehicle_count", (0, 300), "a whole number from 0 to 255"),
    ("vehicle_count", (3,), "a pair [low, high]"),
    ("near_vehicle_share", 1.5, "a finite number >= 0 and <= 1"),
    ("min_vehicle_distance", -3.0, "a finite number > 0 m"),
    ("max_vehicle_distance", 2.0, "a finite number > 3 m"),
    ("backdrop_distance", (400.0, 200.0), "a finite number >= 400 m"),
    ("sensor_noise", float("nan"), "a finite number >= 0"),
])
def test_a_value_no_dataset_can_be_rendered_with_is_refused_naming_the_field(field, value,
                                                                             wanted):
    with pytest.raises(SynthConfigError, match=f"^{field} must be {re.escape(wanted)}, got ") as raised:
        SynthConfig(**{field: value})
    assert raised.value.field == field and isinstance(raised.value, UserError)


def test_the_synth_stage_refuses_the_same_values_naming_its_key():
    synth = {"baseline": -1, "pretrain": {"images": 2, "seed": 0},
             "finetune": {"images": 2, "seed": 1}}
    with pytest.raises(ConfigError, match=r"params section 'synth': baseline must be a finite "
                                          r"number > 0 m, got -1"):
        synth_stage.synth_configs(synth)
    synth = {"pretrain": {"images": 0, "seed": 0}, "finetune": {"images": 2, "seed": 1}}
    with pytest.raises(ConfigError, match="num_images must be a whole number >= 1, got 0"):
        synth_stage.synth_configs(synth)


@pytest.mark.parametrize(("flags", "message"), [
    (["--baseline", "-1"], "--baseline must be a finite number > 0 m, got -1.0"),
    (["--focal", "nan"], "--focal must be a finite number > 0 px, got nan"),
    (["--num", "0"], "--num must be a whole number >= 1, got 0"),
    (["--height", "0"], "--height must be a whole number >= 1 px, got 0"),
    (["--camera-height=-inf"], "--camera-height must be a finite number > 0 m, got -inf"),
    (["--sparse", "--sparse-density", "1.5"],
     "--sparse-density must be a finite number > 0 and <= 1, got 1.5"),
    (["--workers", "0"], "--workers must be a whole number >= 1 (render processes), got 0"),
])
def test_cli_synth_names_the_flag_of_a_bad_value_and_renders_nothing(tmp_path, capsys, flags,
                                                                     message):
    out = tmp_path / "bench"
    assert lrstereo(["synth", "--out", str(out), "--quiet", *flags]) == 1
    error = capsys.readouterr().err
    assert error.strip().splitlines() == [f"lrstereo synth: error: {message}"]
    assert list(tmp_path.iterdir()) == []


def test_cli_synth_writes_a_readable_benchmark(tmp_path):
    out = tmp_path / "bench"
    assert lrstereo(["synth", "--out", str(out), "--num", "2", "--seed", "3", "--height", "48",
                     "--width", "128", "--focal", "150", "--baseline", "2.6", "--quiet"]) == 0
    reader = make_reader("kitti2015", out)
    assert len(reader) == 2
    sample = reader[0]
    assert sample.left.shape == (48, 128, 3)
    assert sample.focal == pytest.approx(150.0) and sample.baseline == pytest.approx(2.6)


# --- the output folder: never two datasets mixed ---------------------------------------------

TWO = SynthConfig(num_images=2, seed=5, height=32, width=64, focal=180.0, baseline=2.16)
THREE = SynthConfig(num_images=3, seed=9, height=32, width=64, focal=180.0, baseline=2.16)


def test_a_non_empty_folder_is_refused_and_left_as_it_was(tmp_path):
    out = tmp_path / "bench"
    render_dataset(out, THREE, progress=False)
    before = _files(out)
    with pytest.raises(UserError, match=r"bench.*not empty.*--replace"):
        render_dataset(out, TWO, progress=False)
    assert _files(out) == before
    # a folder holding anything at all, not only a dataset, is refused the same way
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "todo.txt").write_text("keep me")
    with pytest.raises(UserError, match="not empty"):
        render_dataset(tmp_path / "notes", TWO, progress=False)
    assert (tmp_path / "notes" / "todo.txt").read_text() == "keep me"


def test_replace_replaces_the_whole_dataset_with_the_bytes_of_a_fresh_render(tmp_path):
    out, fresh = tmp_path / "bench", tmp_path / "fresh"
    render_dataset(out, THREE, progress=False)
    assert render_dataset(out, TWO, progress=False, replace=True) == ["000000_10", "000001_10"]
    render_dataset(fresh, TWO, progress=False)
    # no image of the three-image set is left over, and the files are those of a fresh render
    assert _files(out) == _files(fresh)
    assert sorted(path.name for path in tmp_path.iterdir()) == ["bench", "fresh"]  # no temporaries


# `python -m pipeline.cli` with Ctrl-C raising KeyboardInterrupt, as in a terminal. A process
# started with SIGINT ignored (inherited from whatever ran before in this pytest process, or a
# shell's background job) keeps it ignored, and Python then installs no KeyboardInterrupt.
CLI_WITH_CTRL_C = ("import runpy, signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
                   "runpy.run_module('pipeline.cli', run_name='__main__', alter_sys=True)")


def _ignored_signals(pid: int) -> str:
    with open(f"/proc/{pid}/status") as status:
        lines = status.read().splitlines()
    for line in lines:
        if line.startswith("SigIgn:"):
            return line.split()[1]
    return "unknown"


def _stop(process: subprocess.Popen, stop: signal.Signals) -> int:
    """Send `stop` until the process ends (within a minute); its exit code.

    A Ctrl-C that lands inside a finaliser is swallowed there (Python prints "Exception
    ignored" and goes on), so, as a person would, press it again after a few seconds."""
    for _ in range(12):
        process.send_signal(stop)
        try:
            return process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            continue
    ignored = _ignored_signals(process.pid)
    process.kill()
    pytest.fail(f"the render did not stop within a minute of {stop.name} (SigIgn {ignored})")


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGKILL])
def test_an_interrupted_replace_leaves_the_old_dataset_untouched(tmp_path, stop):
    out = tmp_path / "bench"
    render_dataset(out, TWO, progress=False)
    before = _files(out)
    # A replacing render far too long to finish, stopped once its first file is written.
    render = subprocess.Popen(
        [sys.executable, "-c", CLI_WITH_CTRL_C, "synth", "--out", str(out), "--num", "100000",
         "--height", "32", "--width", "64", "--quiet", "--replace"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    rendering = tmp_path / f".bench.rendering-{render.pid}"
    deadline = time.monotonic() + 60
    while not any((rendering / "annotations").glob("*.json")) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert any((rendering / "annotations").glob("*.json")), "the render never started"
    assert _stop(render, stop) != 0
    assert _files(out) == before  # the old dataset, every byte of it
    if stop == signal.SIGINT:  # a clean stop also removes its temporary folder
        assert sorted(path.name for path in tmp_path.iterdir()) == ["bench"]


def test_what_a_killed_render_left_is_removed_by_the_next_render(tmp_path):
    out = tmp_path / "bench"
    render = subprocess.Popen(
        [sys.executable, "-m", "pipeline.cli", "synth", "--out", str(out), "--num", "100000",
         "--height", "32", "--width", "64", "--quiet"], stderr=subprocess.PIPE)
    rendering = tmp_path / f".bench.rendering-{render.pid}"
    kill_once_exists(render, rendering / "annotations" / "000000_10.json")
    assert sorted(path.name for path in tmp_path.iterdir()) == [rendering.name]  # no bench
    assert render_dataset(out, TWO, progress=False) == ["000000_10", "000001_10"]
    assert sorted(path.name for path in tmp_path.iterdir()) == ["bench"]


def test_a_render_killed_between_the_two_renames_of_its_swap_gets_the_old_set_back(tmp_path):
    out, fresh = tmp_path / "bench", tmp_path / "fresh"
    render_dataset(fresh, TWO, progress=False)
    before = _files(fresh)
    # what the swap leaves when killed after moving the old set aside: a process that is gone
    finished = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                              capture_output=True, text=True, check=True)
    os.replace(fresh, tmp_path / f".bench.old-{int(finished.stdout)}")
    with pytest.raises(UserError, match="not empty"):  # the old set is back in its place
        render_dataset(out, THREE, progress=False)
    assert _files(out) == before
    assert sorted(path.name for path in tmp_path.iterdir()) == ["bench"]


def test_replace_refuses_a_folder_that_holds_more_than_a_dataset(tmp_path):
    out = tmp_path / "bench"
    render_dataset(out, TWO, progress=False)
    (out / "my_results.json").write_text("{}")
    with pytest.raises(UserError, match=r"bench.*my_results\.json"):
        render_dataset(out, TWO, progress=False, replace=True)
    assert (out / "my_results.json").is_file() and (out / "image_2").is_dir()
    (tmp_path / "a_file").write_text("x")
    with pytest.raises(UserError, match="a_file.*not a folder"):
        render_dataset(tmp_path / "a_file", TWO, progress=False, replace=True)


def test_cli_synth_refuses_a_used_folder_unless_replace(tmp_path, capsys):
    out = tmp_path / "bench"
    argv = ["synth", "--out", str(out), "--height", "32", "--width", "64", "--seed", "3",
            "--quiet"]
    assert lrstereo([*argv, "--num", "3"]) == 0
    capsys.readouterr()
    assert lrstereo([*argv, "--num", "2"]) == 1
    error = capsys.readouterr().err
    assert "not empty" in error and "--replace" in error and str(out) in error
    assert "Traceback" not in error and len(error.strip().splitlines()) == 1
    assert len(make_reader("kitti2015", out)) == 3  # untouched
    assert lrstereo([*argv, "--num", "2", "--replace"]) == 0
    assert len(make_reader("kitti2015", out)) == 2


def test_cli_synth_into_a_read_only_folder_is_one_line_and_leaves_nothing(tmp_path, capsys):
    with read_only_folder(tmp_path):
        assert lrstereo(["synth", "--out", str(tmp_path / "bench"), "--num", "1", "--height",
                         "32", "--width", "64", "--quiet"]) == 1
        assert list(tmp_path.iterdir()) == []
    error = capsys.readouterr().err.strip()
    assert "\n" not in error
    assert error.startswith(f"lrstereo synth: error: cannot write {tmp_path / 'bench'}: ")
    assert "choose a folder you may write to" in error
