"""scripts/report.py on a small study of real metrics files: SGBM of several block sizes on
rendered pairs, scored by `lrstereo evaluate`, stand in for the experiments' evaluate.json.
The analysis on hand-made records: tests/test_study_analysis.py."""

import importlib.util
import json
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pipeline.cli import main as lrstereo
from pipeline.datasets.splits import read_split
from pipeline.datasets.synthetic import SynthConfig, render_dataset
from pipeline.machine import machine_description, machine_label
from study import analysis, experiments

PROJECT = Path(__file__).resolve().parents[1]


def load_script(name: str):
    """scripts/<name>.py as a module (scripts/ is a folder of commands, not a package)."""
    spec = importlib.util.spec_from_file_location(name, PROJECT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


report = load_script("report")

# experiment -> SGBM block size whose metrics it gets (any distinct real metrics will do)
BLOCKS = {"disp-seed0": 3, "disp-seed1": 5, "disp-depth-seed0": 7, "disp-depth-seed1": 9,
          "fgbg-l06-seed0": 11, "fgbg-l06-seed1": 13, "fgbg-l0-seed0": 15, "sgbm": 5,
          "pretrained": 17}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    data = root / "data"
    render_dataset(data, SynthConfig(num_images=2, seed=3, height=96, width=320), progress=False)
    folder = root / "results"
    params = yaml.safe_load((PROJECT / "params.yaml").read_text())
    for name, block in BLOCKS.items():
        predictions = root / "pred" / str(block)
        if not predictions.is_dir():
            assert lrstereo(["sgbm", "--root", str(data), "--out", str(predictions),
                             "--maxdisp", "96", "--block-size", str(block)]) == 0
        out = folder / name
        assert lrstereo(["evaluate", "--pred", str(predictions), "--gt", str(data),
                         "--out", str(out / "evaluate.json")]) == 0
        if name not in ("sgbm", "pretrained"):
            (out / "run.json").write_text(json.dumps({"seconds": block * 10, "params": params}))
            (out / "finetune.json").write_text(json.dumps({"seconds": block}))
            (out / "finetune_loss.tsv").write_text("step\tloss\n" + "".join(
                f"{step}\t{10 / step}\n" for step in range(1, 21)))
    (folder / "pretrained" / "pretrain.json").write_text(json.dumps({"seconds": 600}))
    (folder / "pretrained" / "pretrain_disp_per_epoch.tsv").write_text(
        "step\tdisp\n1\t3\n2\t2\n3\t1.5\n4\t1.2\n")
    return folder


def metrics(folder, name):
    return json.loads((folder / name / "evaluate.json").read_text())


def test_report_has_every_table_and_the_paper_numbers(study, tmp_path):
    text = report.report("benchmark", tmp_path / "RESULTS.md", folder=study)
    for heading in ("## Setup", "## Table 3", "## Table 4", "## Table 5", "## Paired differences",
                    "## The whole picture", "## The lambda curve", "## Sweep", "## Convergence",
                    "## Expected directions"):
        assert heading in text
    assert "| L_disp + lambda fg/bg (lambda 0.6) (paper) | 1.31 | 1.80 | 1.78 |" in text
    assert "L_depth (ours, 0 seed(s)) | - |" in text  # not run: a dash, not a number
    assert (tmp_path / "figures" / "benchmark_lambda_curve.png").stat().st_size > 1000


def test_convergence_is_the_trend_of_the_last_epochs(study, tmp_path):
    text = report.report("benchmark", tmp_path / "RESULTS.md", folder=study)
    row = next(line for line in text.splitlines() if line.startswith("| pretraining |"))
    # 3, 2, 1.5, 1.2: a line of slope -0.59 per epoch, -1.77 over the 4, mean 1.925
    assert "3.00, 2.00, 1.50, 1.20" in row and "-91.9 %" in row
    falling = list(enumerate([9.0, 1.0, 0.9, 0.8, 0.7, 0.6], start=1))
    assert analysis.late_trend(falling) == pytest.approx(-50.0)  # -0.4 against 0.8; the 9 left out
    flat_after_a_drop = list(enumerate([2.0, 2.0, 1.0, 1.1, 0.9, 1.1, 1.0], start=1))
    assert analysis.late_trend(flat_after_a_drop) == pytest.approx(0.0, abs=1e-9)


def test_profiles_compared_side_by_side(study, tmp_path):
    text = report.report("benchmark-long", tmp_path / "RESULTS.md", folder=study,
                         compare={"benchmark": study})
    section = text.split("## Pretraining length")[1]
    assert "--compare benchmark" in text.splitlines()[2]
    far = analysis.MEASURES["depth EPE 50-80 m (m)"]
    change = analysis.paired(analysis.read_study(study), "disp-depth", far).relative
    rows = [line for line in section.splitlines() if line.startswith("| L_disp + L_depth, ")]
    assert [row.split(" | ")[0] for row in rows] == ["| L_disp + L_depth, benchmark-long",
                                                      "| L_disp + L_depth, benchmark"]
    assert all(f"| {change:+.1f} % |" in row for row in rows)
    with pytest.raises(SystemExit, match="--compare nothing"):
        report.report("benchmark-long", tmp_path / "RESULTS.md", folder=study,
                      compare={"nothing": tmp_path / "empty"})


def test_paired_difference_is_the_mean_of_per_seed_differences(study, tmp_path):
    text = report.report("benchmark", tmp_path / "RESULTS.md", folder=study)
    diffs = [metrics(study, f"disp-depth-seed{s}")["d1"]["all"]
             - metrics(study, f"disp-seed{s}")["d1"]["all"] for s in (0, 1)]
    section = text.split("### L_disp + L_depth - L_disp")[1].split("###")[0]
    row = next(line for line in section.splitlines() if line.startswith("| D1 all (%)"))
    assert f"{statistics.fmean(diffs):.2f} +- {statistics.stdev(diffs):.2f}" in row
    assert ", ".join(f"{d:+.2f}" for d in diffs) in row


def test_expectations_follow_the_numbers(study, tmp_path):
    text = report.report("benchmark", tmp_path / "RESULTS.md", folder=study)
    fgbg = statistics.fmean(metrics(study, f"fgbg-l06-seed{s}")["d1"]["all"] for s in (0, 1))
    sgbm = metrics(study, "sgbm")["d1"]["all"]
    line = next(line for line in text.splitlines() if "beats SGBM on D1 all" in line)
    assert line.endswith("| yes |") == (fgbg < sgbm)


def test_pooled_depth_error_weights_bins_by_pixels(study):
    m = metrics(study, "disp-seed0")
    counts = m["depth_pixels"]
    far = analysis.FAR
    expected = sum(m["depth_epe"][b] * counts[b] for b in far) / sum(counts[b] for b in far)
    assert analysis.pooled(m, "depth_epe", far) == pytest.approx(expected)


def test_setup_names_the_machine_the_runs_recorded(study, tmp_path):
    text = report.report("benchmark", tmp_path / "RESULTS.md", folder=study)
    assert "Cost (the run records do not name the machine): " in text  # run.json of old
    recorded = tmp_path / "recorded"
    shutil.copytree(study, recorded)
    machine = machine_description("cpu")
    for path in recorded.glob("*/run.json"):
        path.write_text(json.dumps({**json.loads(path.read_text()), "machine": machine}))
    text = report.report("benchmark", tmp_path / "RESULTS.md", folder=recorded)
    assert f"Cost on {machine_label(machine)}: " in text


def test_convergence_counts_come_from_the_runs_params(study, tmp_path):
    text = report.report("benchmark", tmp_path / "RESULTS.md", folder=study)
    params = yaml.safe_load((PROJECT / "params.yaml").read_text())  # what the fixture's runs ran
    pairs = len(read_split(PROJECT / params["data"]["finetune"]["train_split"]))
    assert f"for finetuning's {params['finetune']['epochs']} epochs the window" in text
    assert f"(the {pairs} KITTI-like pairs)" in text
    assert f"finetuning on the {pairs}-pair train split" in text


def test_report_without_runs_says_what_to_run(tmp_path):
    with pytest.raises(SystemExit, match="ablation.py"):
        report.report("benchmark", tmp_path / "RESULTS.md", folder=tmp_path / "empty")


def test_ablation_plan_names_are_unique_and_cover_the_grid():
    planned = experiments.experiments(experiments.PARTS, [0, 1, 2])
    names = [name for name, _ in planned]
    assert len(names) == len(set(names))
    assert sum(name.startswith("disp-seed") for name in names) == 3
    lambdas = {o["loss.lambda"] for _, o in planned if o.get("loss.variant") == "disp+fgbg"
               and set(o) == {"loss.variant", "loss.lambda", "finetune.seed"}}
    assert lambdas == set(experiments.LAMBDA_GRID)
    # the report finds each run under the name the plan gives it
    assert experiments.run_name(experiments.lambda_name(0.6), 0) in names


def test_profile_overrides_flatten_to_set_keys():
    assert experiments.flatten({"pretrain": {"loss": {"variant": "disp"}, "epochs": 20},
                             "finetune": {"milestones": [8]}}) == {
        "pretrain.loss.variant": "disp", "pretrain.epochs": 20, "finetune.milestones": [8]}
    assert experiments.set_value([8]) == "[8]" and experiments.set_value(0.6) == "0.6"
    assert experiments.set_value("disp+fgbg") == "disp+fgbg"


def test_ablation_only_runs_the_named_experiments():
    def plan(*args):
        return subprocess.run([sys.executable, "scripts/ablation.py", "--profile", "benchmark",
                               "--list", *args], cwd=PROJECT, capture_output=True, text=True,
                              check=False)
    listed = plan("--parts", "sweep", "--only", "fgbg-l06-depthmax200-seed0")
    assert listed.returncode == 0
    names = [line.split()[0] for line in listed.stdout.splitlines()]
    assert names == ["fgbg-l06-depthmax200-seed0"]
    assert "loss.depth_max=200.0" in listed.stdout and "pretrain.epochs=20" in listed.stdout
    wrong = plan("--parts", "sweep", "--only", "disp-seed0")
    assert wrong.returncode != 0 and "--only disp-seed0" in wrong.stderr
