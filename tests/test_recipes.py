"""Recipes (recipes/<name>.yaml, study.recipes): the paper's gives the paper's settings as the
stages read them, every recipe builds every stage's configs, and `scripts/exp.py` turns one into
the `dvc exp run` command."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from stage_scripts import build_stage_configs, load_stage, stage_module

from study.recipes import (
    RecipeError,
    applied,
    flatten,
    known_recipes,
    recipe_overrides,
    set_flags,
)

PROJECT = Path(__file__).resolve().parents[1]
params_module = stage_module("stage_params")
train_stage, detector_stage, synth_stage = (load_stage(name)
                                            for name in ("train", "detector", "synth"))
COMMITTED = params_module.load_params(PROJECT / "params.yaml")


def with_recipe(name: str) -> dict:
    return applied(COMMITTED, recipe_overrides(PROJECT, name))


def test_the_papers_recipe_is_the_papers_settings():
    params = with_recipe("paper")
    for phase in ("pretrain", "finetune"):
        model, loss, recipe = train_stage.phase_configs(params, phase)
        assert (model.width, model.num_hourglasses, model.maxdisp, model.variant) == \
            (32, 3, 192, "stackhourglass")
        assert recipe.crop == (256, 512) and recipe.batch_size == 12 and recipe.lr == 0.001
        assert loss.variant == "disp+fgbg" and loss.lam == 0.6 and loss.beta == 1.0
    _, _, pretrain = train_stage.phase_configs(params, "pretrain")
    _, _, finetune = train_stage.phase_configs(params, "finetune")
    assert pretrain.epochs == 10 and pretrain.milestones == ()        # constant lr
    assert finetune.epochs == 300 and finetune.milestones == (200,)   # 1e-4 after epoch 200
    weights, _ = detector_stage.detector_config(params["detector"])
    assert weights == "coco" and params["detector"]["arch"] == "resnet50_fpn"
    assert params_module.dataset_section(params["data"], "pretrain").kind == "drivingstereo"
    assert params_module.dataset_section(params["data"], "pretrain").options == \
        {"resolution": "half"}
    assert params_module.dataset_section(params["data"], "finetune").kind == "kitti2015"
    assert params_module.runtime_settings(params).processes == 2     # batch 12 on 2 GPUs
    # on real data the synthetic sets are not rendered
    assert not synth_stage.used(params, "pretrain") and not synth_stage.used(params, "finetune")


@pytest.mark.parametrize("name", known_recipes(PROJECT))
def test_every_recipe_builds_every_stage_config(name):
    build_stage_configs(with_recipe(name))


def test_a_recipe_is_set_key_by_key_and_added_where_params_lack_it():
    assert flatten({"data": {"pretrain": {"options": {"resolution": "half"}}}, "a": {}}) == \
        {"data.pretrain.options.resolution": "half", "a": {}}
    assert set_flags({"pretrain.crop": [256, 512], "x.y": None}) == \
        ["-S", "++pretrain.crop=[256, 512]", "-S", "++x.y=null"]
    with pytest.raises(RecipeError, match="no recipe recipes/nope.yaml; recipes: .*paper"):
        recipe_overrides(PROJECT, "nope")


def test_the_command_runs_dvc_exp_run_with_the_recipe_then_your_options():
    shown = subprocess.run([sys.executable, "scripts/exp.py", "paper", "--queue", "-S",
                            "finetune.epochs=5", "--print"], cwd=PROJECT, capture_output=True,
                           text=True, check=False)
    assert shown.returncode == 0, shown.stderr
    command = shown.stdout.strip()
    assert command.startswith("dvc exp run -S ++data.pretrain.kind=drivingstereo")
    assert command.endswith("--queue -S finetune.epochs=5")
    assert "'++pretrain.crop=[256, 512]'" in command
    wrong = subprocess.run([sys.executable, "scripts/exp.py", "nope"], cwd=PROJECT,
                           capture_output=True, text=True, check=False)
    assert wrong.returncode == 1 and wrong.stderr.startswith("exp: no recipe")
    assert yaml.safe_load((PROJECT / "recipes" / "paper.yaml").read_text())["loss"]["lambda"] == 0.6


@pytest.mark.parametrize("extra", [[], ["-S", "loss.lambda=2"], ["--queue"],
                                   ["--queue", "-S", "loss.lambda=0.6,2"]])
def test_the_paper_recipe_without_its_data_names_every_missing_item_and_changes_nothing(
        tmp_path, extra):
    if Path("/data/DrivingStereo").exists() or Path("/data/kitti2015").exists():
        pytest.skip("this machine has the paper's datasets at the default roots")
    status = ["git", "status", "--porcelain", "--untracked-files=all"]
    before = subprocess.run(status, cwd=PROJECT, capture_output=True, text=True, check=True)
    done = subprocess.run([sys.executable, str(PROJECT / "scripts" / "exp.py"), "paper", *extra],
                          cwd=PROJECT, capture_output=True, text=True, check=False, timeout=300,
                          env={**os.environ, "TORCH_HOME": str(tmp_path / "torch-home")})
    assert done.returncode == 1, done.stdout + done.stderr
    assert "nothing was run, queued or changed" in done.stderr and "Traceback" not in done.stderr
    for missing in ("/data/DrivingStereo: dataset root not found",
                    "/data/kitti2015/training: dataset root not found",
                    "maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth into the folder"):
        assert missing in done.stderr
    assert ("lambda must be in [0, 1], got 2" in done.stderr) == ("2" in " ".join(extra))
    after = subprocess.run(status, cwd=PROJECT, capture_output=True, text=True, check=True)
    assert after.stdout == before.stdout  # no params.yaml, dvc.lock or data rewritten
