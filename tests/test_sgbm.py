"""The StereoSGBM baseline: hole filling, and matching real rendered pairs through the CLI."""

import json

import numpy as np
import pytest

from pipeline.baselines.opencv_sgbm import SGBMConfig, fill_invalid_disparities, sgbm_disparity
from pipeline.cli import main as lrstereo
from pipeline.datasets import make_reader
from pipeline.datasets.synthetic import SynthConfig, render_dataset


def test_fill_takes_the_smaller_end_of_each_gap_and_the_one_end_at_a_border():
    disparity = np.array([[0, 8, 0, 0, 3, 0],
                          [0, 0, 0, 0, 0, 0]], dtype=np.float32)
    valid = disparity > 0
    filled = fill_invalid_disparities(disparity, valid)
    np.testing.assert_array_equal(filled[0], [8, 8, 3, 3, 3, 3])
    np.testing.assert_array_equal(filled[1], np.zeros(6))  # nothing to fill from


def test_config_rejects_an_even_block_size():
    with pytest.raises(ValueError, match="odd"):
        SGBMConfig(block_size=4)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    render_dataset(root, SynthConfig(num_images=2, seed=5, height=96, width=320), progress=False)
    return root


def test_sgbm_matches_a_rendered_pair(rendered):
    sample = make_reader("kitti2015", rendered)[0]
    disparity, matched = sgbm_disparity(sample.left, sample.right, SGBMConfig(maxdisp=96))
    assert disparity.shape == sample.disparity.shape and np.all(disparity >= 0)
    assert 0.3 < matched.mean() < 1.0  # SGBM leaves holes; they are filled
    error = np.abs(disparity - sample.disparity)[sample.valid & matched]
    assert np.median(error) < 1.0, f"median error {np.median(error):.2f} px where SGBM matched"


def test_cli_writes_predictions_that_evaluate_scores(rendered, tmp_path, capsys):
    predictions = tmp_path / "sgbm"
    assert lrstereo(["sgbm", "--root", str(rendered), "--out", str(predictions),
                     "--maxdisp", "96"]) == 0
    assert sorted(p.name for p in predictions.glob("*.png")) == ["000000_10.png", "000001_10.png"]
    assert "matched" in capsys.readouterr().out
    out = tmp_path / "metrics.json"
    assert lrstereo(["evaluate", "--pred", str(predictions), "--gt", str(rendered),
                     "--out", str(out)]) == 0
    metrics = json.loads(out.read_text())
    assert metrics["images"] == 2 and 0 < metrics["d1"]["all"] < 50


def test_cli_names_a_missing_root(tmp_path, capsys):
    assert lrstereo(["sgbm", "--root", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 1
    assert "nope" in capsys.readouterr().err


def test_an_out_that_is_a_file_is_one_line_before_any_matching(rendered, tmp_path, capsys):
    notes = tmp_path / "notes.txt"
    notes.write_text("mine")
    assert lrstereo(["sgbm", "--root", str(rendered), "--out", str(notes)]) == 1
    error = capsys.readouterr().err.strip()
    assert error == (f"lrstereo sgbm: error: cannot write {notes / '000000_10.png'}: {notes} is "
                     "a file, not a folder; choose another path")
    assert notes.read_text() == "mine"
