"""The `lrstereo` console script lists every subcommand and runs one end to end; a write it
cannot do (a full disk, a folder as --out, a read-only folder) is one line and exit 1, and a
folder name that is not UTF-8 is read and written like any other."""

import importlib
import json
import os
import pkgutil
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from output_failure_helpers import one_error_line, read_only_folder, run_lrstereo

import pipeline.commands
from pipeline.cli import COMMANDS, build_parser
from pipeline.datasets.synthetic import SynthConfig, render_dataset

LRSTEREO = Path(sys.executable).parent / "lrstereo"


def test_every_command_module_is_listed_and_shown_in_help(capsys):
    # the command modules on disk, not a copy of the list: a new module must be registered
    # (a module named _x holds flags that commands share, not a command)
    modules = sorted(info.name for info in pkgutil.iter_modules(pipeline.commands.__path__)
                     if not info.name.startswith("_"))
    assert sorted(COMMANDS) == modules
    result = subprocess.run([str(LRSTEREO), "--help"], capture_output=True, text=True, check=True)
    parser = build_parser()
    for name in modules:
        module = importlib.import_module(f"pipeline.commands.{name}")
        assert callable(module.add_arguments) and callable(module.run)
        assert name in result.stdout
        with pytest.raises(SystemExit) as exit_info:
            parser.parse_args([name, "--help"])
        assert exit_info.value.code == 0
        assert capsys.readouterr().out.startswith(f"usage: lrstereo {name}")


def test_a_command_imports_its_own_module_only(tmp_path):
    """`lrstereo summary` and `lrstereo --help` do not wait seconds for torch: `main` gives
    arguments to the command it runs only."""
    look = ("import json, sys\nfrom pipeline.cli import main\ntry:\n    main(sys.argv[1:])\n"
            "except SystemExit:\n    pass\nprint(json.dumps(sorted(name for name in sys.modules "
            "if name == 'torch' or name.startswith('pipeline.commands.'))))")

    def imported(*argv):
        done = subprocess.run([sys.executable, "-c", look, *argv], cwd=tmp_path,
                              capture_output=True, text=True, check=True)
        return json.loads(done.stdout.splitlines()[-1])

    assert imported("--help") == []
    assert imported("summary", "missing.json") == ["pipeline.commands.summary"]
    stats = imported("stats", "--help")
    assert "pipeline.commands.stats" in stats and "pipeline.commands.predict" not in stats


def test_synth_then_stats_through_the_console_script(tmp_path):
    out = tmp_path / "bench"
    subprocess.run([str(LRSTEREO), "synth", "--out", str(out), "--num", "2", "--seed", "3",
                    "--height", "48", "--width", "128", "--quiet"], check=True)
    assert len(list((out / "image_2").glob("*.png"))) == 2
    stats = tmp_path / "stats.json"
    subprocess.run([str(LRSTEREO), "stats", "--root", str(out), "--out", str(stats)], check=True)
    assert '"images": 2' in stats.read_text()


# --- writing the output: one line, exit 1, nothing half-written ------------------------------

@pytest.fixture(scope="module")
def small_set(tmp_path_factory):
    """Two rendered 48 x 128 pairs, and a folder of predictions for them (the ground truth)."""
    root = tmp_path_factory.mktemp("small") / "bench"
    render_dataset(root, SynthConfig(num_images=2, seed=3, height=48, width=128),
                   progress=False)
    predictions = root.parent / "pred"
    predictions.mkdir()
    for path in (root / "disp_occ_0").glob("*.png"):
        shutil.copy(path, predictions / path.name)
    return root, predictions


def _scoring_runs(small_set, out) -> dict[str, list[str]]:
    root, predictions = small_set
    return {"stats": ["stats", "--root", str(root), "--out", str(out)],
            "evaluate": ["evaluate", "--pred", str(predictions), "--gt", str(root),
                         "--out", str(out)]}


@pytest.mark.parametrize("command", ["stats", "evaluate"])
def test_a_full_disk_is_one_line_and_leaves_no_json(small_set, tmp_path, command):
    out = tmp_path / "results" / "metrics.json"
    result = run_lrstereo(_scoring_runs(small_set, out)[command], full_disk_for=out)
    assert result.returncode == 1
    assert one_error_line(result.stderr, f"lrstereo {command}") == (
        f"lrstereo {command}: error: cannot write {out}: No space left on device; free space "
        "on that disk, or write the file elsewhere")
    assert sorted(path.name for path in out.parent.iterdir()) == []  # no 0-byte JSON, no temporary


@pytest.mark.parametrize("command", ["stats", "evaluate"])
def test_an_out_that_is_a_folder_or_below_a_file_is_one_line(small_set, tmp_path, command):
    folder = tmp_path / "metrics.json"
    folder.mkdir()
    result = run_lrstereo(_scoring_runs(small_set, folder)[command])
    assert result.returncode == 1
    assert f"cannot write {folder}: it is a folder" in one_error_line(result.stderr,
                                                                      f"lrstereo {command}")
    assert list(folder.iterdir()) == []
    a_file = tmp_path / "notes.txt"
    a_file.write_text("mine")
    result = run_lrstereo(_scoring_runs(small_set, a_file / "metrics.json")[command])
    assert result.returncode == 1
    assert f"{a_file} is a file, not a folder" in one_error_line(result.stderr,
                                                                 f"lrstereo {command}")
    assert a_file.read_text() == "mine"


@pytest.mark.parametrize("command", ["stats", "evaluate"])
def test_an_out_in_a_read_only_folder_is_one_line(small_set, tmp_path, command):
    folder = tmp_path / "results"
    folder.mkdir()
    with read_only_folder(folder):
        result = run_lrstereo(_scoring_runs(small_set, folder / "metrics.json")[command])
        assert list(folder.iterdir()) == []
    assert result.returncode == 1
    line = one_error_line(result.stderr, f"lrstereo {command}")
    assert f"cannot write {folder / 'metrics.json'}: " in line and "choose a folder" in line


# A folder name the OS accepts and UTF-8 does not: byte 0xE9 (Latin-1 "é") on its own. Python
# hands it over as a surrogate; OpenCV's imread/imwrite crashed on it (exit 139, no message).
NON_UTF8_FOLDER = os.fsdecode(b"caf\xe9")


def test_a_folder_name_that_is_not_utf8_is_read_and_written_by_every_command(small_set, tmp_path):
    root, _ = small_set
    base = tmp_path / NON_UTF8_FOLDER
    shutil.copytree(root, base / "bench")
    stats = run_lrstereo(["stats", "--root", str(base / "bench"), "--out", str(base / "stats.json")])
    assert stats.returncode == 0, stats.stderr
    assert json.loads((base / "stats.json").read_text())["images"] == 2
    sgbm = run_lrstereo(["sgbm", "--root", str(base / "bench"), "--out", str(base / "pred"),
                         "--maxdisp", "32"])
    assert sgbm.returncode == 0, sgbm.stderr
    evaluate = run_lrstereo(["evaluate", "--pred", str(base / "pred"), "--gt", str(base / "bench"),
                             "--out", str(base / "metrics.json")])
    assert evaluate.returncode == 0, evaluate.stderr
    assert json.loads((base / "metrics.json").read_text())["images"] == 2


@pytest.mark.parametrize("command", ["synth", "sgbm"])
def test_the_folder_writing_commands_on_a_read_only_or_full_disk_are_one_line(small_set, tmp_path,
                                                                               command):
    """synth into a read-only folder; sgbm there and onto a full disk."""
    root, _ = small_set
    out = tmp_path / "out"
    args = {"synth": ["synth", "--out", str(out), "--num", "1", "--height", "48", "--width", "128"],
            "sgbm": ["sgbm", "--root", str(root), "--out", str(out), "--maxdisp", "32"]}[command]
    out.mkdir()
    with read_only_folder(out):
        result = run_lrstereo(args)
        assert list(out.iterdir()) == []
    assert result.returncode == 1
    assert f"cannot write {out}" in one_error_line(result.stderr, f"lrstereo {command}")
    if command == "synth":  # into a new folder only: the full disk's link would make it not empty
        return
    result = run_lrstereo(args, full_disk_for=out / "000000_10.png")
    assert result.returncode == 1
    line = one_error_line(result.stderr, f"lrstereo {command}")
    assert "No space left on device" in line, line


def test_sgbm_on_a_pair_narrower_than_its_disparity_range_is_one_line(small_set, tmp_path):
    root, _ = small_set  # 128 px wide: OpenCV crashed the process on it at maxdisp 128
    result = run_lrstereo(["sgbm", "--root", str(root), "--out", str(tmp_path / "out")])
    assert result.returncode == 1
    assert "the pair is 128 px wide: SGBM with maxdisp 128 matches over 128 disparities and " \
        "needs at least 129 px" in one_error_line(result.stderr, "lrstereo sgbm")
