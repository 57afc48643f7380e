"""The decisive study's plan (study/decisive/plan.py): which runs, with which overrides, in which order.

A pretraining is trained once only if every run that shares it comes in one block; lambda is
read from the tuning runs' records as the study runner (study.runner) writes them.
"""

from __future__ import annotations

import json

import pytest

from study.decisive import plan as decisive
from study.layout import LAMBDA_GRID


def pretraining_of(overrides: dict) -> tuple:
    return tuple(sorted((k, v) for k, v in overrides.items() if k.startswith("pretrain.")))


def blocks_of(planned) -> list:
    blocks = []
    for _, overrides in planned:
        if not blocks or blocks[-1] != pretraining_of(overrides):
            blocks.append(pretraining_of(overrides))
    return blocks


def test_runs_sharing_a_pretraining_come_in_one_block():
    planned = decisive.experiments(decisive.FIRST_ROUND, lam=0.4)
    names = [name for name, _ in planned]
    assert len(names) == len(set(names))
    blocks = blocks_of(planned)
    assert len(blocks) == len(set(blocks)) == 2 * 5  # 2 seeds x (3 variants + 2 controls)
    both = decisive.experiments(decisive.PARTS, lam=0.0, fg_lam=0.8)
    names = [name for name, _ in both]
    assert len(names) == len(set(names)) and len(blocks_of(both)) == len(set(blocks_of(both)))


def test_the_plan_has_the_seeds_and_parts_the_study_needs():
    planned = dict(decisive.experiments(decisive.FIRST_ROUND, lam=0.4))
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
    planned = dict(decisive.experiments(decisive.FIRST_ROUND, lam=0.4))
    matched = planned["fgbg-depth-matched-any-p1-seed0"]
    assert matched["pretrain.masks"] == matched["finetune.masks"] == "depth-matched-any"
    assert matched["pretrain.loss.lambda"] == matched["loss.lambda"] == 0.4
    assert matched["pretrain.seed"] == 1 and matched["finetune.seed"] == 0
    assert planned["fgbg-oracle-p0-seed1"]["pretrain.masks"] == "oracle"
    assert planned["fgbg-p0-seed0"]["finetune.masks"] == "detector"
    disp = planned["disp-p0-seed0"]
    assert disp["pretrain.loss.variant"] == disp["loss.variant"] == "disp"


def test_error_maps_are_kept_for_the_first_seed_pair_only():
    planned = [name for name, _ in decisive.experiments(decisive.FIRST_ROUND, lam=0.4)]
    pictured = sorted(name for name in planned if decisive.pictured(name))
    assert pictured == sorted(f"{v}-p0-seed0" for v in (*decisive.MAIN_VARIANTS,
                                                        *decisive.CONTROL_VARIANTS))


def test_the_fgbg_runs_wait_for_lambda():
    planned = [name for name, _ in decisive.experiments(decisive.FIRST_ROUND, lam=None)]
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


# --- the second round ---------------------------------------------------------------------------

def test_the_weighted_part_comes_first_with_three_sources_at_the_papers_lambda_and_three_seeds():
    planned = decisive.second_round(decisive.SECOND_ROUND, lam=0.0, fg_lam=None)
    weighted = [(n, o) for n, o in planned if "-l06-" in n and not n.startswith("tune-")]
    assert [n for n, _ in planned[:len(weighted)]] == [n for n, _ in weighted]
    assert len(weighted) == 3 * 3 * 3 and len(blocks_of(weighted)) == 9
    control = dict(weighted)["fgbg-background-matched-l06-p2-seed1"]
    assert control["pretrain.masks"] == control["finetune.masks"] == "background-matched"
    assert control["pretrain.loss.lambda"] == control["loss.lambda"] == 0.6
    assert control["pretrain.seed"] == 2 and control["finetune.seed"] == 1
    assert dict(weighted)["fgbg-l06-p0-seed0"]["finetune.masks"] == "detector"


def test_the_third_seed_part_repeats_the_first_round_and_adds_the_new_control_at_its_lambda():
    planned = dict(decisive.second_round(("seed2",), lam=0.0, fg_lam=None))
    tuning = [n for n in planned if n.startswith("tune-p2-")]
    assert len(tuning) == 3 * (len(LAMBDA_GRID) + 2)
    assert all(planned[n]["pretrain.seed"] == 2 for n in tuning)
    for variant in ("disp", "disp-depth", "fgbg", "fgbg-oracle"):
        assert f"{variant}-p2-seed2" in planned
    assert "fgbg-p2-sparse-seed0" in planned and "fgbg-oracle-p2-sparse-seed0" not in planned
    assert {n for n in planned if n.startswith("fgbg-background-matched-p")} == {
        f"fgbg-background-matched-p{p}-seed{s}" for p in (0, 1, 2) for s in (0, 1, 2)}
    assert planned["fgbg-background-matched-p0-seed0"]["loss.lambda"] == 0.0
    assert decisive.second_round(("seed2",), lam=None, fg_lam=None) == []


def test_the_fg_lambda_part_waits_for_its_lambda_and_skips_one_already_run():
    assert decisive.second_round(("fg-lambda",), lam=0.0, fg_lam=None) == []
    assert decisive.second_round(("fg-lambda",), lam=0.0, fg_lam=0.6) == []
    planned = dict(decisive.second_round(("fg-lambda",), lam=0.0, fg_lam=0.8))
    assert len(planned) == 27 and planned["fgbg-oracle-l08-p1-seed2"]["loss.lambda"] == 0.8


def test_the_fg_lambda_is_the_lowest_mean_d1_fg_over_both_tuning_seeds(tmp_path):
    for pretrain_seed in decisive.TUNING_SEEDS:
        for lam in LAMBDA_GRID:
            for seed in decisive.FINETUNE_SEEDS:
                run = tmp_path / f"{decisive.tuning_variant(lam, pretrain_seed=pretrain_seed)}-seed{seed}"
                run.mkdir(parents=True)
                # seed 0's tuning prefers 0.4, seed 2's 0.8; over both 0.8 wins
                best = 0.4 if pretrain_seed == 0 else 0.8
                fg = 20 + abs(lam - best) * (1 if pretrain_seed == 0 else 3)
                (run / "evaluate.json").write_text(json.dumps({"d1": {"all": 9.0, "fg": fg}}))
                (run / "run.json").write_text("{}")
    assert decisive.fg_lambda(tmp_path) == pytest.approx(0.8)
    assert decisive.chosen_lambda(tmp_path) == 0.0  # D1 all ties: the lower lambda


def test_the_power_part_pretrains_each_variant_from_six_more_seeds_in_the_portable_mode():
    planned = decisive.experiments(["power"], lam=0.0)
    assert len(planned) == len(decisive.POWER_SEEDS) * len(decisive.POWER_VARIANTS) == 24
    names = [name for name, _ in planned]
    assert names[:4] == ["fgbg-l06-p3-seed0", "fgbg-oracle-l06-p3-seed0",
                         "fgbg-background-matched-pooled-l06-p3-seed0", "disp-depth-p3-seed0"]
    # the control of this round is the one matched over the set
    assert planned[2][1]["pretrain.masks"] == planned[2][1]["finetune.masks"] == (
        "background-matched-pooled")
    for name, overrides in planned:
        assert overrides["runtime.portable"] is True and overrides["finetune.seed"] == 0
        assert overrides["pretrain.seed"] == int(name.split("-p")[-1].split("-")[0])
        if name.startswith("fgbg"):
            assert overrides["loss.lambda"] == overrides["pretrain.loss.lambda"] == 0.6
        else:
            assert overrides["loss.variant"] == overrides["pretrain.loss.variant"] == "disp+depth"
    # no name of the earlier rounds is planned again
    earlier = {name for name, _ in decisive.experiments(decisive.PARTS[:-1], lam=0.0,
                                                         fg_lam=0.8)}
    assert not earlier & set(names)
    assert decisive.planned_pretrain_seeds(0.6) == (0, 1, 2, 3, 4, 5, 6, 7, 8)
    assert decisive.planned_pretrain_seeds(0.0) == (0, 1, 2)
