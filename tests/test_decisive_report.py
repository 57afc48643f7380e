"""The decisive study's numbers and words (study.decisive_analysis, study.decisive_text) and its
report command, on hand-made records whose verdicts can be worked out by hand.

A study here is what read_study gives: run name -> {"metrics": evaluate.json}. The records
vary one figure at a time, so each test knows which direction must come out.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from study import decisive
from study import decisive_analysis as analysis
from study import decisive_text as text

PROJECT = Path(__file__).resolve().parents[1]
SEEDS = [(p, f) for p in decisive.PRETRAIN_SEEDS for f in decisive.FINETUNE_SEEDS]
# a fixed, small, zero-mean jitter per (pretrain seed, finetune seed)
JITTER = dict(zip(SEEDS, (0.02, -0.01, -0.01, 0.015, -0.02, 0.005)))


def metrics(d1=(5.0, 10.0, 4.0), epe=1.0, depth=10.0, disparity=1.0, pixels=100,
            fg_pixels=10, **bins) -> dict:
    """An evaluate.json with the same value in every bin; `bins` sets single bins, e.g.
    depth_epe={"60-70": 3.0}."""
    record = {"images": 40, "d1": dict(zip(("all", "fg", "bg"), d1)),
              "epe": {"all": epe, "fg": epe, "bg": epe}}
    for group, count in (("all", pixels), ("fg", fg_pixels), ("bg", pixels - fg_pixels)):
        suffix = "" if group == "all" else f"_{group}"
        record[f"depth_pixels{suffix}"] = dict.fromkeys(analysis.ALL_BINS, count)
        record[f"depth_epe{suffix}"] = dict.fromkeys(analysis.ALL_BINS, depth)
        record[f"epe_by_depth{suffix}"] = dict.fromkeys(analysis.ALL_BINS, disparity)
    for key, values in bins.items():
        record[key].update(values)
    return record


def add(study: dict, variant: str, make, sparse: bool = False) -> None:
    """Runs of `variant` for every seed pair: make(jitter, pretrain_seed) -> metrics."""
    for (p, f), jitter in JITTER.items():
        study[decisive.main_name(variant, p, f, sparse)] = {"metrics": make(jitter, p)}


def far(value: float, **kwargs) -> dict:
    """Metrics whose 60-80 m depth EPE (all and fg) is `value`."""
    long = dict.fromkeys(analysis.LONG, value)
    return metrics(depth_epe=long, depth_epe_fg=dict(long), **kwargs)


def verdict_of(study: dict, words: str, lam=None) -> str:
    """The verdict of the expected direction whose wording holds `words`."""
    found, = [v.verdict for v in analysis.expected_directions(study, lam) if words in v.expectation]
    return found


def test_a_consistent_gain_holds_and_noise_is_not_shown():
    study = {}
    add(study, "disp", lambda j, p: far(10.0 + j))
    add(study, "disp-depth", lambda j, p: far(8.0 - j))        # -20 %, every pair
    add(study, "fgbg", lambda j, p: far(10.0 + 3 * j))          # noise around L_disp's
    gain = analysis.compare(study, "disp-depth", "disp", "depth EPE 60-80 m")
    assert gain.relative == pytest.approx(-20.0) and gain.direction() == -1
    assert len(gain.pairs) == 6 and set(gain.by_pretraining) == {0, 1}
    noise = analysis.compare(study, "fgbg", "disp", "depth EPE 60-80 m")
    assert noise.direction() == 0
    assert verdict_of(study, "60-80 m depth EPE") == "holds"
    assert "**lower with L_disp + L_depth**" in text.comparison(
        "L_disp + L_depth", "L_disp", "depth EPE 60-80 m", gain)
    assert "**not shown to differ**" in text.comparison("fg/bg", "L_disp", "depth EPE 60-80 m",
                                                        noise)


def test_each_pretraining_seed_keeps_its_own_mean_difference():
    study = {}
    add(study, "disp", lambda j, p: far(10.0))
    add(study, "disp-depth", lambda j, p: far(10.0 + (-3.0 if p == 0 else 0.5) + j / 10))
    d = analysis.compare(study, "disp-depth", "disp", "depth EPE 60-80 m")
    assert d.by_pretraining[0] == pytest.approx(-3.0, abs=0.01)
    assert d.by_pretraining[1] == pytest.approx(0.5, abs=0.01)
    assert d.direction() == 0  # the two pretrainings disagree: the interval holds zero
    assert "per pretraining seed -3.00, +0.50" in text.comparison("a", "b", "depth EPE 60-80 m", d)


def test_the_near_range_band_and_the_d1_limit():
    study = {}
    near = dict.fromkeys(analysis.NEAR, 1.0)
    add(study, "disp", lambda j, p: metrics(d1=(5.0 + j, 10.0, 4.0), depth_epe=dict(near)))
    # 0-20 m: +1 % (inside +-5 % with its interval); D1 all +10 % (beyond the 2 % limit)
    add(study, "disp-depth", lambda j, p: metrics(
        depth_epe={b: 1.01 + j / 100 for b in analysis.NEAR}))
    add(study, "fgbg", lambda j, p: metrics(d1=(5.5 - j, 9.0 - j, 4.0)))
    assert verdict_of(study, "0-20 m") == "holds"
    assert verdict_of(study, "D1 all") == "fails"
    # fg/bg against the unsplit loss on D1 fg: 9.0 against 10.0 on every pair
    assert verdict_of(study, "D1 fg") == "holds"
    # a near-range error 20 % lower misses the band too, and the verdict says which way
    add(study, "disp-depth", lambda j, p: metrics(depth_epe={b: 0.8 + j / 100 for b in analysis.NEAR}))
    assert verdict_of(study, "0-20 m") == "fails (lower)"


def write_tuning(study: dict, d1_of_lambda) -> None:
    for f in decisive.FINETUNE_SEEDS:
        for lam in (0.0, 0.2, 0.4, 0.6, 0.8, 1.0):
            name = f"{decisive.tuning_variant(lam)}-seed{f}"
            study[name] = {"metrics": metrics(d1=(d1_of_lambda(lam) + 0.01 * f, 10.0, 4.0))}


def test_the_lambda_optimum_inside_the_grid():
    study = {}
    write_tuning(study, lambda lam: 5.0 + abs(lam - 0.4))
    check, = analysis.lambda_checks(study, 0.4)
    assert check.verdict == "holds" and "chosen lambda 0.4" in check.measured
    # an end of the grid chosen: fails only when it is shown lower than every lambda inside
    ends = {}
    write_tuning(ends, lambda lam: 5.0 + (1 - lam))
    check, = analysis.lambda_checks(ends, 1.0)
    assert check.verdict == "fails" and "against lambda 0.8" in check.measured
    flat = {}
    write_tuning(flat, lambda lam: 5.0 + (0.3 if lam == 0.6 else 0.0))  # 1.0 ties 0.2, 0.4, 0.8
    check, = analysis.lambda_checks(flat, 1.0)
    assert check.verdict == "not shown"
    curve = analysis.lambda_curve(study, "D1 all")
    assert curve["0.4"].mean == pytest.approx(5.01) and curve["0.4"].seeds == 3
    assert curve["disp"] is None  # no reference run yet


def test_the_controls_summary_follows_the_directions():
    study = {}
    add(study, "disp", lambda j, p: far(10.0 + j, d1=(5.0, 10.0, 4.0)))
    add(study, "fgbg", lambda j, p: far(9.0 + j, d1=(5.0 + j, 9.0 + j, 4.0)))
    add(study, "fgbg-oracle", lambda j, p: far(9.0 - j, d1=(5.0 - j, 8.0 + j, 4.0)))
    # depth-matched random masks as good as the detector's on every measure
    add(study, "fgbg-depth-matched-any", lambda j, p: far(9.0 - j, d1=(5.0 - j, 9.0 - j, 4.0)))
    summary = text.semantics_summary(study)
    assert "that the split's effect comes from the masks' semantics is not shown" in summary
    assert "oracle's masks do better than the detector's on D1 fg" in summary
    # now the detector's masks beat depth-matched ones on D1 fg
    add(study, "fgbg-depth-matched-any", lambda j, p: far(9.0 - j, d1=(5.0 - j, 9.8 - j, 4.0)))
    assert "train better than depth-matched random masks on D1 fg" in \
        text.semantics_summary(study)


def test_bin_rows_give_disparity_beyond_80_m_and_depth_inside():
    study = {}
    add(study, "disp", lambda j, p: metrics(epe_by_depth={"80-inf": 2.0 + j}))
    add(study, "disp-depth", lambda j, p: metrics(epe_by_depth={"80-inf": 2.5 + j}))
    rows = {r.bin: r for r in analysis.bin_rows(study, "disp-depth")}
    assert rows["80-inf"].depth is None and rows["80-inf"].disparity.relative == \
        pytest.approx(25.0)
    assert rows["60-70"].depth.mean == pytest.approx(0.0) and rows["60-70"].pixels_fg == 10


def write_folder(folder: Path) -> None:
    """A finished-looking partial study on disk, as scripts/ablation.py writes it."""
    study = {}
    add(study, "disp", lambda j, p: far(10.0 + j))
    add(study, "disp-depth", lambda j, p: far(8.0 - j))
    write_tuning(study, lambda lam: 5.0 + abs(lam - 0.4))
    params = {"model": {"width": 8, "num_hourglasses": 1, "maxdisp": 128},
              "pretrain": {"epochs": 40, "lr": 0.001, "milestones": [30]},
              "finetune": {"epochs": 10, "milestones": [8]}}
    for name, entry in study.items():
        run = folder / name
        run.mkdir(parents=True)
        (run / "evaluate.json").write_text(json.dumps(entry["metrics"]))
        (run / "run.json").write_text(json.dumps({"name": name, "seconds": 100,
                                                  "params": params}))
        (run / "finetune.json").write_text(json.dumps({"seconds": 90, "steps": 400}))
        (run / "pretrained_evaluate.json").write_text(json.dumps(entry["metrics"]))
    image = (np.random.default_rng(0).random((16, 40, 3)) * 255).astype(np.uint8)
    import cv2
    cv2.imwrite(str(folder / decisive.main_name("disp", 0, 0) / "error_000160_10.png"), image)


def test_the_report_command_writes_a_report_of_the_finished_runs(tmp_path):
    sys.path.insert(0, str(PROJECT / "scripts"))
    import decisive_report

    write_folder(tmp_path / "runs")
    out = tmp_path / "docs" / "RESULTS.md"
    report = decisive_report.report("decisive", out, folder=tmp_path / "runs")
    assert "in progress: 30 of the 72 runs" in report  # 12 main + 18 tuning runs done
    assert "Chosen: **0.4**" in report
    assert "| holds |" in report  # the 60-80 m gain of the hand-made records
    for figure in ("bins", "lambda", "error_maps"):
        assert (out.parent / "figures" / f"decisive_{figure}.png").is_file()
    assert "figures/decisive_lambda.png" in report
    assert "]()" not in report  # every figure drawn and linked
    pretrained = report[report.index("Before finetuning"):]
    assert "| L_disp + L_depth | 2 |" in pretrained  # one model per pretraining seed


def test_a_figure_not_drawn_is_named_not_linked_empty():
    assert text.image("controls", "figures/c.png") == "![controls](figures/c.png)"
    assert text.image("controls", "") == "*(controls: no figure yet, its runs have not finished)*"


def test_the_report_command_runs_as_a_script_on_an_empty_study(tmp_path):
    result = subprocess.run([sys.executable, "scripts/decisive_report.py", "--profile",
                             "no-such-profile", "--out", str(tmp_path / "R.md")],
                            cwd=PROJECT, capture_output=True, text=True, check=False)
    assert result.returncode != 0 and "profiles/no-such-profile.yaml" in result.stderr


def test_the_paper_networks_cost_is_read_from_the_benchmark():
    estimate = decisive.Estimate(runs=72, pretrain_steps=40000, finetune_steps=26880,
                                 pretrain_rate=0.35, finetune_rate=0.35)
    cost = {"median_s": {"study model": 0.35, "paper network": 1.4}, "ratio": 4.0,
            "precision": "bf16", "repeats": 5}
    context = text.Context(command="", profile="decisive", params=None, planned=72, lam=None,
                           figures={}, mask_stats=None, estimate=estimate, model_cost=cost)
    words = text.estimate_words(context)
    assert f"{estimate.hours:.1f} h of training" in words and "takes 4.0x" in words
    assert f"about {4 * estimate.hours:.0f} h" in words and "beyond the study's 10 h" in words
    cheap = {**cost, "ratio": 1.2}
    assert "within the study's 10 h" in text.estimate_words(
        text.Context(**{**context.__dict__, "model_cost": cheap}))
