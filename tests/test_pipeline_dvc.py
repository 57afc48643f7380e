"""The whole DVC pipeline, end to end, in a temporary git repository with tiny params.

`dvc repro` runs every stage; `dvc exp run -S loss.lambda=...` reruns only finetune and evaluate
(pretraining has a loss of its own); `dvc metrics diff` lists the d1 and depth keys; two
training processes from params give the weights of torchrun launched by hand; a run on other
data with a given detector renders no synthetic set; scripts/studies.py queues a part of the
study with DVC's queue, trains the shared pretraining once and a detector missing from the cache
once, and exports the metrics, starting DVC's queue worker again when it stops early.
"""

import io
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from study.runner import run_record
from study.tiny_project import COMMAND_TIMEOUT_S, make_tiny_project, project_environment, run

PROJECT = Path(__file__).resolve().parents[1]

def run_json(args, cwd, env):
    """A `dvc ... --json` command's standard output, parsed (its log goes to stderr)."""
    result = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, check=False,
                            timeout=COMMAND_TIMEOUT_S)
    assert result.returncode == 0, f"{' '.join(args)} failed:\n{result.stderr}"
    return json.loads(result.stdout)


@pytest.fixture(scope="module")
def repo(tmp_path_factory):
    env = project_environment(OMP_NUM_THREADS="1")
    root = make_tiny_project(tmp_path_factory.mktemp("pipeline"), env)
    log = run(["dvc", "repro"], root, env)
    run(["git", "add", "-A"], root, env)
    run(["git", "commit", "-qm", "repro"], root, env)
    yield root, env, log
    # no queue worker of the study tests outlives the module
    subprocess.run(["dvc", "queue", "stop", "--kill"], cwd=root, env=env, capture_output=True,
                   check=False, timeout=COMMAND_TIMEOUT_S)


def test_repro_runs_every_stage_and_writes_metrics(repo):
    root, _, log = repo
    for stage in ("synth@pretrain", "synth@finetune", "detector", "masks@pretrain",
                  "masks@finetune", "stats", "pretrain", "finetune", "evaluate"):
        assert f"Running stage '{stage}'" in log
    metrics = json.loads((root / "results/evaluate/metrics.json").read_text())
    assert metrics["images"] == 2
    assert set(metrics["d1"]) == {"all", "fg", "bg"}
    assert "70-80" in metrics["depth_epe"] and "80-inf" in metrics["depth_epe"]
    pretrained = json.loads((root / "results/evaluate/pretrained/metrics.json").read_text())
    assert pretrained["images"] == 2
    assert len(list((root / "results/evaluate/disp_0").glob("*.png"))) == 2
    assert (root / "data/masks/finetune.h5").is_file()
    assert json.loads((root / "results/masks/finetune/metrics.json").read_text())["images"] == 6


def test_the_tiny_pipeline_gives_the_committed_fingerprint_of_its_kind(repo):
    """The portable mode's check (scripts/fingerprint.py) on this module's tiny project, before
    any other test changes it: its outputs and one training step against every committed kind;
    it fails where this kind's own record, from the same code, gives other bits."""
    from pipeline.machine import kind_name, machine_description

    root, _, _ = repo
    env = {name: value for name, value in project_environment().items()
           if name != "OMP_NUM_THREADS"}  # the step at the portable mode's thread count
    done = subprocess.run([sys.executable, str(PROJECT / "scripts" / "fingerprint.py"), "--lock",
                           str(root / "dvc.lock")], capture_output=True, text=True, check=False,
                          env=env, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    kind = kind_name(machine_description())
    mine = PROJECT / "results" / "fingerprints" / f"{kind}.json"
    if not mine.is_file():
        assert "no fingerprint committed for this kind" in done.stdout
    elif json.loads(mine.read_text())["code"] in done.stdout:  # recorded from other code
        assert "not comparable" in done.stdout
    else:
        assert f"{kind} (this kind): the same bits" in done.stdout, done.stdout


def stale_stages(root, env) -> set[str]:
    return set(run_json(["dvc", "status", "--json"], root, env))


def test_a_params_change_makes_stale_only_the_stages_that_read_it(repo):
    root, env, _ = repo
    assert stale_stages(root, env) == set()
    original = (root / "params.yaml").read_text()
    params = yaml.safe_load(original)
    try:
        params["data"]["finetune"]["train_split"] = "data/splits/val.txt"
        (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
        # the masks of a set cover all its images: its split does not concern them
        assert stale_stages(root, env) == {"stats", "finetune", "evaluate"}
        params["masks"]["score_threshold"] = 0.9
        (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
        assert stale_stages(root, env) == {"stats", "masks@pretrain", "masks@finetune",
                                           "pretrain", "finetune", "evaluate"}
    finally:
        (root / "params.yaml").write_text(original)


def test_editing_an_imported_module_makes_its_stages_stale(repo):
    root, env, _ = repo
    viz = root / "pipeline" / "viz.py"
    original = viz.read_text()
    try:
        viz.write_text(original + "\n# an edit\n")
        assert stale_stages(root, env) == {"evaluate"}
        io_module = root / "pipeline" / "io.py"
        io_text = io_module.read_text()
        io_module.write_text(io_text + "\n# an edit\n")
        try:
            assert stale_stages(root, env) == {"synth@pretrain", "synth@finetune", "detector",
                                               "masks@pretrain", "masks@finetune", "stats",
                                               "pretrain", "finetune", "evaluate"}
        finally:
            io_module.write_text(io_text)
    finally:
        viz.write_text(original)


def test_experiment_reruns_only_training_and_changes_metrics(repo):
    root, env, _ = repo
    before = (root / "results/evaluate/metrics.json").read_text()
    log = run(["dvc", "exp", "run", "-S", "loss.lambda=0.2"], root, env)
    for stage in ("synth@pretrain", "synth@finetune", "detector", "masks@pretrain",
                  "masks@finetune", "stats", "pretrain"):
        assert f"Running stage '{stage}'" not in log
    for stage in ("finetune", "evaluate"):
        assert f"Running stage '{stage}'" in log
    assert (root / "results/evaluate/metrics.json").read_text() != before

    changed = run_json(["dvc", "metrics", "diff", "--json"], root, env)["results/evaluate/metrics.json"]
    assert any(key.startswith("d1.") for key in changed)
    assert any(key.startswith("depth_epe.") for key in changed)


def test_a_new_mask_cache_retrains_from_scratch_instead_of_resuming(repo):
    root, env, _ = repo
    log = run(["dvc", "exp", "run", "-S", "masks.score_threshold=0.9"], root, env)
    # (evaluate reruns only if the weights change: the tiny detector may find no vehicle at
    # either threshold, and then training from scratch gives the same weights again)
    for stage in ("masks@pretrain", "masks@finetune", "pretrain", "finetune"):
        assert f"Running stage '{stage}'" in log
    assert log.count("input.mask_cache") >= 2 and log.count("Starting this phase over") == 2
    for phase in ("pretrain", "finetune"):
        summary = json.loads((root / "results" / phase / "metrics.json").read_text())
        assert summary["resumed_from_epoch"] is None and summary["steps"] == 2


def test_plots_diff_renders_every_declared_plot_without_a_remote(repo):
    root, env, _ = repo
    plots = run_json(["dvc", "plots", "diff", "--json"], root, env)
    assert not plots.get("errors"), plots.get("errors")
    data = plots["data"]
    assert "Training loss (finetune)" in data
    assert any(name.startswith("results/evaluate/images/") for name in data)
    depth_rows = data["Depth EPE per bin (m)"][0]["content"]["data"]["values"]
    assert {"0-10", "70-80"} <= {row["bin"] for row in depth_rows}


def test_two_training_processes_from_params_give_the_weights_of_torchrun_by_hand(repo):
    root, env, _ = repo
    run(["git", "checkout", "--", "params.yaml", "dvc.lock"], root, env)
    # 2 images per process: BatchNorm of the coarsest SPP branch needs more than one value
    log = run(["dvc", "exp", "run", "-S", "runtime.nproc_per_node=2", "-S", "pretrain.batch_size=4",
               "pretrain"], root, env)
    assert "launching 2 training processes" in log
    summary = json.loads((root / "results/pretrain/metrics.json").read_text())
    assert summary["world_size"] == 2
    from_params = (root / "models/pretrain/model.pt").read_bytes()
    # the documented way without the params: torchrun launched by hand, a fresh start
    (root / "models/pretrain/checkpoint.pt").unlink()
    shutil.rmtree(root / "models/pretrain/live")
    torchrun = Path(sys.executable).with_name("torchrun")
    run([str(torchrun), "--standalone", "--nproc_per_node", "2", "stages/train.py", "pretrain"],
        root, env)
    import torch
    first = torch.load(io.BytesIO(from_params), weights_only=True)["state_dict"]
    second = torch.load(root / "models/pretrain/model.pt", weights_only=True)["state_dict"]
    assert first.keys() == second.keys()
    assert all(torch.equal(first[key], second[key]) for key in first)
    run(["git", "checkout", "--", "params.yaml", "dvc.lock"], root, env)
    run(["dvc", "checkout", "-q"], root, env)


def test_a_run_on_other_data_with_a_given_detector_renders_no_synthetic_set(repo, tmp_path):
    root, env, _ = repo
    run(["git", "checkout", "--", "params.yaml", "dvc.lock"], root, env)
    run(["dvc", "checkout", "-q"], root, env)
    # "real" data: a copy of the synthetic sets elsewhere, and the trained detector as a file
    shutil.copytree(root / "data/synth/pretrain", tmp_path / "real_pretrain")
    shutil.copytree(root / "data/synth/kitti", tmp_path / "real_finetune")
    shutil.copy(root / "models/detector/model.pt", tmp_path / "detector.pt")
    log = run(["dvc", "exp", "run", "-S", f"data.pretrain.root={tmp_path / 'real_pretrain'}",
               "-S", f"data.finetune.root={tmp_path / 'real_finetune'}",
               "-S", f"detector.weights={tmp_path / 'detector.pt'}"], root, env)
    assert "the pretrain set is not used by this run's params" in log
    assert "the finetune set is not used by this run's params" in log
    for folder in ("data/synth/pretrain", "data/synth/kitti"):
        assert sorted(p.name for p in (root / folder).iterdir()) == ["NOT_RENDERED.txt"]
    lock = yaml.safe_load((root / "dvc.lock").read_text())["stages"]
    detector_deps = {dep["path"] for dep in lock["detector"]["deps"]}
    assert str(tmp_path / "real_pretrain") not in detector_deps
    assert json.loads((root / "results/evaluate/metrics.json").read_text())["images"] == 2
    run(["git", "checkout", "--", "params.yaml", "dvc.lock"], root, env)
    run(["dvc", "checkout", "-q"], root, env)


def commit_study_recipe(root, env, name):
    """Commit recipes/<name>.yaml, whose variants share one pretraining (L_disp), on a clean
    workspace; return the studies.py command that runs its variants at finetuning seed 0."""
    (root / "recipes" / f"{name}.yaml").write_text("pretrain:\n  loss: {variant: disp}\n")
    run(["git", "checkout", "--", "params.yaml", "dvc.lock"], root, env)
    run(["git", "add", "-A"], root, env)
    run(["git", "commit", "-qm", f"the {name} recipe"], root, env)
    # the tiny runs take seconds: look at the queue every 2 s, not a study's 60
    return [sys.executable, "scripts/studies.py", "run", "--recipe", name, "--parts",
            "variants", "--seeds", "0", "--poll-seconds", "2"]


def test_the_study_runner_queues_its_runs_trains_shared_stages_once_and_exports(repo):
    root, env, _ = repo
    # two of the recipe's three variants: the one without masks and the one with them
    studies = commit_study_recipe(root, env, "shared") + ["--only", "disp-seed0", "fgbg-l06-seed0"]

    with (root / "params.yaml").open("a") as params:
        params.write("# an uncommitted edit\n")
    refused = subprocess.run(studies, cwd=root, env=env, capture_output=True, text=True,
                             check=False, timeout=COMMAND_TIMEOUT_S)
    assert refused.returncode != 0 and "uncommitted" in refused.stderr
    run(["git", "checkout", "--", "params.yaml"], root, env)

    # as where dvc.lock was written on another CPU: the detector it records is not in the cache
    # (one this CPU's training would give), which each experiment would retrain
    recorded = yaml.safe_load((root / "dvc.lock").read_text())["stages"]["detector"]["outs"][0]
    (root / ".dvc" / "cache" / "files" / "md5" / recorded["md5"][:2] / recorded["md5"][2:]).unlink()
    (root / recorded["path"]).unlink()

    log = run(studies, root, env)
    assert log.count("study: queued") == 2 and "2 run(s) exported" in log
    assert "detector" in log.split("once in the workspace")[0].splitlines()[-1]
    study = root / "results" / "ablation" / "shared"
    d1, pretrainings = {}, set()
    for name, variant in (("disp-seed0", "disp"), ("fgbg-l06-seed0", "disp+fgbg")):
        record = json.loads((study / name / "run.json").read_text())
        assert record["params"]["loss"]["variant"] == variant
        assert record["params"]["pretrain"]["loss"]["variant"] == "disp"
        assert record["experiment"] and record["machine"]["cpu_count"] >= 1
        assert (study / name / "finetune_loss.tsv").read_text().startswith("step\t")
        d1[name] = json.loads((study / name / "evaluate.json").read_text())["d1"]["all"]
        # DVC's run cache gave the later experiment the first one's pretraining: its record,
        # seconds and all, is the same
        pretrainings.add((study / name / "pretrain.json").read_text())
        # the workspace's detector, trained once before the runs were queued, restored in each
        queue_log = run(["dvc", "queue", "logs", name], root, env)
        assert "Stage 'detector' didn't change" in queue_log, queue_log
    assert len(pretrainings) == 1
    assert len(set(d1.values())) > 1, d1  # the losses change the model
    assert json.loads((study / "pretrained" / "evaluate.json").read_text())["images"] == 2

    again = run(studies, root, env)
    assert "study: queued" not in again and "0 run(s) exported" in again

    # work committed while a run trains does not become the run's commit: its baseline does
    baseline = run(["git", "rev-parse", "HEAD"], root, env).strip()
    run(["git", "commit", "--allow-empty", "-qm", "later work"], root, env)
    late = run_record(root, "fgbg-l06-seed0", "shared", {}, record["experiment"], None)
    run(["git", "reset", "-q", "--soft", "HEAD~1"], root, env)
    assert late["commit"] == baseline == record["commit"]


def test_a_study_whose_queue_loses_its_worker_starts_one_again(repo, tmp_path):
    root, env, _ = repo
    # a worker here starts a run within seconds: 30 s with none running tell a stopped one
    studies = commit_study_recipe(root, env, "stopped") + [
        "--only", "disp-seed0", "fgbg-l06-seed0", "--restart-after", "30"]
    log = tmp_path / "study.log"
    with log.open("w") as output:
        study = subprocess.Popen(studies, cwd=root, env=env, stdout=output,
                                 stderr=subprocess.STDOUT)
        # `dvc queue stop` once the first run is running: the worker finishes that run and
        # exits, as one that stops early does (treeverse/dvc#10562), the second run still queued
        deadline = time.time() + 600
        while "Running" not in run(["dvc", "queue", "status"], root, env):
            assert study.poll() is None and time.time() < deadline, log.read_text()
            time.sleep(2)
        # work committed while the runs train: the runner still finds them, at their baseline
        baseline = run(["git", "rev-parse", "HEAD"], root, env).strip()
        run(["git", "commit", "--allow-empty", "-qm", "work committed while a study trains"],
            root, env)
        run(["dvc", "queue", "stop"], root, env)
        study.wait(timeout=900)
    text = log.read_text()
    assert study.returncode == 0, text
    assert "none runs; starting its worker again" in text and "2 run(s) exported" in text, text
    assert text.count("study: queued") == 2, text
    folder = root / "results" / "ablation" / "stopped"
    names = {"disp-seed0", "fgbg-l06-seed0"}
    assert {path.parent.name for path in folder.glob("*/run.json")} == names
    for name in names:
        assert json.loads((folder / name / "run.json").read_text())["commit"] == baseline
    # what a runner started again now sees: its runs at the commit they were queued from (the
    # shared recipe's disp-seed0, from another commit, is not taken for this one's), and none
    # of them from HEAD alone
    look = ("import json, sys; from pathlib import Path; "
            "from study.runner import experiments_state, read_baselines; root = Path('.'); "
            "print(json.dumps([experiments_state(root, read_baselines(root, 'stopped')), "
            "experiments_state(root)]))")
    found, from_head = json.loads(run([sys.executable, "-c", look], root, env))
    assert {name: found[name]["state"] for name in names} == {name: "done" for name in names}
    for name in names:
        parent = run(["git", "rev-parse", f"{found[name]['rev']}^"], root, env).strip()
        assert parent == baseline
    assert not names & set(from_head)
