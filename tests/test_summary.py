"""`lrstereo summary`: two evaluate.json files side by side, a screen wide, and one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys

BINS = ("0-10", "10-20", "20-30", "30-40", "40-50", "50-60", "60-70", "70-80", "80-inf")


def evaluate_json(path, d1, epe, depth):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"d1": dict(zip(("all", "fg", "bg"), d1)),
                                "epe": dict(zip(("all", "fg", "bg"), epe)),
                                "depth_epe": {b: depth * (i + 1) for i, b in enumerate(BINS)}}))
    return path


def summary(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "pipeline.cli", "summary", *args], cwd=cwd,
                          capture_output=True, text=True, check=False)


def test_the_table_has_a_row_per_file_and_fits_a_screen(tmp_path):
    before = evaluate_json(tmp_path / "pretrained" / "metrics.json", (24.36, 34.65, 22.35),
                           (2.97, 3.987, 2.771), 0.5)
    after = evaluate_json(tmp_path / "finetuned" / "metrics.json", (14.16, 23.98, 12.25),
                          (1.966, 3.494, 1.668), 0.25)
    done = summary(str(before), str(after))
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert max(len(line) for line in lines) <= 80
    first = next(line.split()[1:] for line in lines if line.startswith("pretrained"))
    assert first == ["24.36", "34.65", "22.35", "2.970", "3.987", "2.771"]
    assert "1.966" in done.stdout and "70-80" in done.stdout and "80-inf" not in done.stdout
    # the depth rows: one number per bin up to 80 m
    depth = [line.split() for line in lines if line.startswith("finetuned")][1]
    assert depth[1:] == [f"{0.25 * (i + 1):.2f}" for i in range(8)]
    labelled = summary(str(before), str(after), "--labels", "a", "b")
    assert labelled.stdout.count("\na ") == 2
    for labels in (["a"], ["a", "b", "c"]):  # one per file, or it is said (no row dropped)
        wrong = summary(str(before), str(after), "--labels", *labels)
        assert wrong.returncode == 1 and wrong.stdout == ""
        assert f"--labels gives {len(labels)} label(s) for 2 file(s)" in wrong.stderr


def test_the_default_files_are_the_evaluate_stages_and_a_missing_one_is_named(tmp_path):
    missing = summary(cwd=tmp_path)
    assert missing.returncode == 1
    assert missing.stderr.strip().count("\n") == 0
    assert "results/evaluate/pretrained/metrics.json not found" in missing.stderr
    (tmp_path / "x.json").write_text("[1, 2]")
    wrong = summary(str(tmp_path / "x.json"))
    assert wrong.returncode == 1 and "not an evaluate.json" in wrong.stderr
