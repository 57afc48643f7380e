"""The decisive study's plan (study/decisive.py): which runs, with which overrides, in which order.

A pretraining is trained once only if every run that shares it comes in one block; lambda is
read from the tuning runs' records as scripts/ablation.py writes them.
"""

from __future__ import annotations

import json

import pytest

from study import decisive
from study.experiments import LAMBDA_GRID


def pretraining_of(overrides: dict) -> tuple:
    return tuple(sorted((k, v) for k, v in overrides.items() if k.startswith("pretrain.")))


def test_runs_sharing_a_pretraining_come_in_one_block():
    planned = decisive.experiments(decisive.PARTS, lam=0.4)
    names = [name for name, _ in planned]
    assert len(names) == len(set(names))
    blocks = []
    for _, overrides in planned:
        if not blocks or blocks[-1] != pretraining_of(overrides):
            blocks.append(pretraining_of(overrides))
    assert len(blocks) == len(set(blocks)) == 2 * 5  # 2 seeds x (3 variants + 2 controls)


def test_the_plan_has_the_seeds_and_parts_the_study_needs():
    planned = dict(decisive.experiments(decisive.PARTS, lam=0.4))
    tuning = [n for n in planned if n.startswith("tune-")]
    sparse = [n for n in planned if "-sparse-" in n]
    controls = [n for n in planned if n.startswith(decisive.CONTROL_VARIANTS)]
    assert len(tuning) == 3 * (len(LAMBDA_GRID) + 2)
    assert len(sparse) == 3 * 2 * 3 and len(controls) == 2 * 2 * 3
    assert len(planned) == len(tuning) + 2 * 3 * 2 * 3 + len(controls)
    for name in tuning:
        assert planned[name]["data.finetune.val_split"] == "data/splits/kitti2015_tune.txt"
        assert planned[name]["pretrain.loss.variant"] == "disp+depth"
    for name in sparse:
        assert planned[name]["synth.finetune.sparse"] is True
    assert "data.finetune.val_split" not in planned["fgbg-p1-seed2"]


def test_each_variant_pretrains_and_finetunes_with_its_own_loss_and_masks():
    planned = dict(decisive.experiments(decisive.PARTS, lam=0.4))
    matched = planned["fgbg-depth-matched-p1-seed0"]
    assert matched["pretrain.masks"] == matched["finetune.masks"] == "depth-matched"
    assert matched["pretrain.loss.lambda"] == matched["loss.lambda"] == 0.4
    assert matched["pretrain.seed"] == 1 and matched["finetune.seed"] == 0
    assert planned["fgbg-oracle-p0-seed1"]["pretrain.masks"] == "oracle"
    assert planned["fgbg-p0-seed0"]["finetune.masks"] == "detector"
    disp = planned["disp-p0-seed0"]
    assert disp["pretrain.loss.variant"] == disp["loss.variant"] == "disp"


def test_error_maps_are_kept_for_the_first_seed_pair_only():
    planned = [name for name, _ in decisive.experiments(decisive.PARTS, lam=0.4)]
    pictured = sorted(name for name in planned if decisive.pictured(name))
    assert pictured == sorted(f"{v}-p0-seed0" for v in (*decisive.MAIN_VARIANTS,
                                                        *decisive.CONTROL_VARIANTS))


def test_the_fgbg_runs_wait_for_lambda():
    planned = [name for name, _ in decisive.experiments(decisive.PARTS, lam=None)]
    assert planned[0].startswith("tune-") and not any(n.startswith("fgbg") for n in planned)
    assert "disp-p1-seed0" in planned


def write_tuning(folder, d1_of_lambda, seeds=decisive.FINETUNE_SEEDS):
    for lam in LAMBDA_GRID:
        for seed in seeds:
            run = folder / (f"tune-fgbg-l{lam:g}".replace(".", "") + f"-seed{seed}")
            run.mkdir(parents=True)
            (run / "evaluate.json").write_text(json.dumps({"d1": {"all": d1_of_lambda(lam, seed)}}))
            (run / "run.json").write_text("{}")


def test_lambda_is_the_lowest_mean_d1_on_the_tuning_split(tmp_path):
    # lambda 0.4 is lowest on average though 0.8 wins one seed
    write_tuning(tmp_path, lambda lam, seed: 10 + abs(lam - 0.4) + (-0.9 if (lam, seed) == (0.8, 0) else 0))
    assert decisive.chosen_lambda(tmp_path) == pytest.approx(0.4)
    (tmp_path / "tune-fgbg-l02-seed2" / "run.json").unlink()  # an unfinished run: no choice yet
    assert decisive.chosen_lambda(tmp_path) is None
