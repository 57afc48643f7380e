"""The study's reports on hand-made records whose every verdict can be worked out by hand:
reading runs (study.runs), the measures (study.measures), the paper's ablations page, the
precision page and the two-run comparison, the decisive study's findings and page, the mask
sources' statistics on real rendered data, and the report command on a real folder."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.datasets import make_reader
from pipeline.datasets.synthetic import SynthConfig, render_dataset
from pipeline.machine import machine_description, machine_label
from pipeline.masks.store import MaskEntry, cache_attrs, write_mask_store
from study.ablations import page as ablations_page
from study.ablations.figures import draw_lambda_curve
from study.decisive import fg_lambda_retired
from study.decisive import figures as decisive_figures
from study.decisive import findings as decisive_findings
from study.decisive import page as decisive_page
from study.decisive import plan as decisive_plan
from study.decisive.runs import by_seed_pair
from study.mask_statistics import depth_match, mask_source_stats
from study.measures import ALL_BINS, FAR, LONG, NEAR, pooled
from study.precision import page as precision_page
from study.runs import by_seed, machines_of, read_study

PROJECT = Path(__file__).resolve().parents[1]


def metrics(d1=(5.0, 10.0, 4.0), epe=1.0, depth=10.0, disparity=1.0, bias=0.0, pixels=100,
            fg_pixels=10, **bins) -> dict:
    """An evaluate.json with the same value in every bin; `bins` sets single bins, e.g.
    depth_epe={"60-70": 3.0}."""
    record = {"images": 40, "d1": dict(zip(("all", "fg", "bg"), d1)),
              "epe": {"all": epe, "fg": epe, "bg": epe}}
    for group, count in (("all", pixels), ("fg", fg_pixels), ("bg", pixels - fg_pixels)):
        suffix = "" if group == "all" else f"_{group}"
        record[f"depth_pixels{suffix}"] = dict.fromkeys(ALL_BINS, count)
        record[f"depth_epe{suffix}"] = dict.fromkeys(ALL_BINS, depth)
        record[f"epe_by_depth{suffix}"] = dict.fromkeys(ALL_BINS, disparity)
        record[f"depth_bias{suffix}"] = dict.fromkeys(ALL_BINS, bias)
        record[f"depth_median{suffix}"] = dict.fromkeys(ALL_BINS, depth)
    for key, values in bins.items():
        record[key].update(values)
    return record


MACHINE = {"cpu_model": "Some CPU", "cpu_count": 2, "torch": "2.14.1", "torch_threads": 2,
           "cpu_flags": ["avx2"], "device": "cpu"}


# --- reading and measures -----------------------------------------------------------------------

def test_read_study_reads_each_finished_runs_records(tmp_path):
    run = tmp_path / "disp-seed0"
    run.mkdir()
    (run / "evaluate.json").write_text(json.dumps(metrics(epe=1.25)))
    (run / "run.json").write_text(json.dumps({"seconds": 7, "machine": MACHINE}))
    (run / "finetune_disp_per_epoch.tsv").write_text("timestamp\tstep\tdisp\n0\t1\t2.5\n0\t2\t1.5\n")
    (tmp_path / "unfinished").mkdir()  # no evaluate.json: not a run yet
    study = read_study(tmp_path)
    assert list(study) == ["disp-seed0"]
    assert study["disp-seed0"]["finetune_disp_per_epoch.tsv"] == [(1, 2.5), (2, 1.5)]
    assert machines_of(study) == (["Some CPU, 2 cores, torch 2.14.1, 2 threads"], 0)
    assert read_study(tmp_path / "nothing") == {}


def test_two_generations_of_one_cpu_name_are_two_machines(tmp_path):
    # virtual machines name AMD EPYCs of different generations (and speeds) alike
    for name, generation in (("disp-seed0", "family 25 model 17"), ("disp-seed1", "family 26 model 2"),
                             ("disp-seed2", None)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "evaluate.json").write_text(json.dumps(metrics(epe=1.0)))
        machine = {**MACHINE, "cpu_generation": generation} if generation else MACHINE
        (tmp_path / name / "run.json").write_text(json.dumps({"seconds": 7, "machine": machine}))
    assert machines_of(read_study(tmp_path)) == (
        ["Some CPU (family 25 model 17), 2 cores, torch 2.14.1, 2 threads",
         "Some CPU (family 26 model 2), 2 cores, torch 2.14.1, 2 threads",
         "Some CPU, 2 cores, torch 2.14.1, 2 threads"], 0)


def test_this_machine_is_recorded_with_the_cpu_generation_of_its_cpuinfo():
    cpuinfo = Path("/proc/cpuinfo")
    if not cpuinfo.exists() or "cpu family" not in cpuinfo.read_text():
        pytest.skip("no x86 /proc/cpuinfo here")
    fields = dict(line.split(":", 1) for line in cpuinfo.read_text().splitlines() if ":" in line)
    fields = {key.strip(): value.strip() for key, value in fields.items()}
    recorded = machine_description()
    assert recorded["cpu_generation"] == f"family {fields['cpu family']} model {fields['model']}"
    assert f"({recorded['cpu_generation']})" in machine_label(recorded)


def test_runs_are_found_by_their_own_variant_and_seeds():
    study = {"disp-seed0": {"metrics": metrics(epe=1.0)},
             "disp-depth-seed0": {"metrics": metrics(epe=2.0)},
             "fgbg-p2-seed1": {"metrics": metrics(epe=3.0)},
             "fgbg-p2-sparse-seed1": {"metrics": metrics(epe=4.0)}}
    assert {s: m["epe"]["all"] for s, m in by_seed(study, "disp").items()} == {0: 1.0}
    assert list(by_seed_pair(study, "fgbg")) == [(2, 1)]
    assert by_seed_pair(study, "fgbg", sparse=True)[(2, 1)]["epe"]["all"] == 4.0


def test_pooled_weights_each_bin_by_its_pixels():
    m = metrics(depth_epe={"50-60": 1.0, "60-70": 2.0, "70-80": 4.0},
                depth_pixels={"50-60": 10, "60-70": 30, "70-80": 0})
    assert pooled(m, "depth_epe", FAR) == pytest.approx((1.0 * 10 + 2.0 * 30) / 40)
    empty = metrics(depth_pixels=dict.fromkeys(ALL_BINS, 0))
    assert pooled(empty, "depth_epe", NEAR) is None


# --- the paper's ablations ----------------------------------------------------------------------

def ablation_study(depth_gain=(8.0, 8.2, 7.8), split=(9.0, 9.4, 8.6), fg=(11.0, 11.2, 10.8)):
    """L_disp, L_disp + L_depth and lambda 0.6 over seeds 0-2: 50-80 m depth EPE 10 m for
    L_disp, `depth_gain` and `split` per seed; D1 fg 12 % for L_disp, `fg` for the split."""
    study = {}
    for seed in range(3):
        study[f"disp-seed{seed}"] = {"metrics": metrics(d1=(5.0, 12.0, 4.0))}
        study[f"disp-depth-seed{seed}"] = {"metrics": metrics(
            d1=(5.0, 12.0, 4.0), depth_epe=dict.fromkeys(FAR, depth_gain[seed]))}
        study[f"fgbg-l06-seed{seed}"] = {"metrics": metrics(
            d1=(5.0, fg[seed], 4.0), depth_epe=dict.fromkeys(FAR, split[seed]))}
    return study


def checks_by_name(study: dict) -> dict:
    return {check.expectation: check for check in ablations_page.expectations(study)}


def test_a_far_gain_holds_only_where_its_interval_shows_it_and_is_big_enough():
    checks = checks_by_name(ablation_study())
    depth = checks["L_disp + L_depth: 50-80 m depth EPE -15 % or better"]
    assert depth.verdict == "holds" and depth.measured.startswith("-20.0 % [")
    split = checks["L_disp + lambda fg/bg (lambda 0.6): 50-80 m depth EPE -15 % or better"]
    assert split.verdict == "shown; not shown to reach 15 %"


def test_a_far_gain_whose_interval_reaches_zero_is_not_shown():
    # the depth loss: -20 % on the mean, but one seed gains nothing: not shown
    study = ablation_study(depth_gain=(6.0, 6.0, 10.0))
    check = checks_by_name(study)["L_disp + L_depth: 50-80 m depth EPE -15 % or better"]
    assert check.verdict == "not shown"
    assert "| not shown |" in ablations_page.section_expectations(study)


def test_the_fg_check_rests_on_the_interval_and_sgbm_on_each_seed():
    checks = checks_by_name(ablation_study(fg=(11.0, 13.5, 10.0)))  # mean lower, not shown
    fg = checks["fg/bg split lowers foreground D1 against L_disp"]
    assert fg.verdict == "not shown" and " points [" in fg.measured
    study = ablation_study()
    study["sgbm"] = {"metrics": metrics(d1=(14.0, 20.0, 12.0), epe=0.5)}
    checks = checks_by_name(study)
    assert checks["learned (L_disp + lambda fg/bg) beats SGBM on D1 all"].verdict == "holds"
    assert checks["learned (L_disp + lambda fg/bg) beats SGBM on EPE all"].verdict == "fails"


def test_late_trend_and_the_lr_drop_window():
    epochs = list(enumerate([5.0, 3.0, 1.0, 0.9, 0.8, 0.7, 0.6], start=1))
    assert ablations_page.late_trend(epochs) == pytest.approx(-50.0)
    assert ablations_page.late_trend(epochs[:2]) is None
    assert ablations_page.lr_drop_in_window({"epochs": 10, "milestones": [8]})
    assert not ablations_page.lr_drop_in_window({"epochs": 10, "milestones": [5]})


def test_the_ablations_page_has_its_tables_and_a_figure(tmp_path):
    study = ablation_study()
    study["fgbg-l0-seed0"] = {"metrics": metrics(d1=(5.5, 13.0, 4.0))}
    study["pretrained"] = {"metrics": metrics(), "pretrain.json": {"seconds": 600},
                           "pretrain_disp_per_epoch.tsv": [(1, 3.0), (2, 2.0), (3, 1.5)]}
    params = {"model": {"width": 8, "num_hourglasses": 1, "maxdisp": 128},
              "synth": {"height": 128, "width": 416, "focal": 360.0, "baseline": 1.08,
                        "pretrain": {"images": 400}},
              "finetune": {"epochs": 10, "milestones": [8]}}
    context = ablations_page.Context(
        recipe="benchmark-long", overrides={"pretrain": {"epochs": 40}}, params=params,
        train_pairs=160, command="python scripts/report.py ablations", figure="figures/x.png",
        discussion="benchmark-long_discussion.md", superseded="It supersedes X (commit abc).")
    page = ablations_page.render(context, study)
    for heading in ("## Table 3", "## Table 4", "## Table 5", "## Paired differences",
                    "## The lambda curve (seed 0)", "## Convergence", "## Discussion"):
        assert heading in page
    assert "It supersedes X (commit abc)." in page and "(paper)" in page
    assert draw_lambda_curve(study, tmp_path / "curve.png")
    assert (tmp_path / "curve.png").stat().st_size > 0


# --- precision and two single runs --------------------------------------------------------------

def precision_study() -> dict:
    # EPE: bf16 higher by 0.1 on every seed (shown); D1 all: +1, -1, +0.5 (not shown)
    values = {0: ((5.0, 1.0), (6.0, 1.1)), 1: ((5.0, 2.0), (4.0, 2.1)), 2: ((5.0, 3.0), (5.5, 3.1001))}
    study = {}
    for seed, ((d1_fp32, epe_fp32), (d1_bf16, epe_bf16)) in values.items():
        study[f"fp32-seed{seed}"] = {"metrics": metrics(d1=(d1_fp32, 10.0, 4.0), epe=epe_fp32)}
        study[f"bf16-seed{seed}"] = {"metrics": metrics(d1=(d1_bf16, 10.0, 4.0), epe=epe_bf16)}
    return study


def test_the_precision_page_says_not_shown_where_the_interval_holds_zero():
    rows = {line.split(" | ")[0].lstrip("| "): line
            for line in precision_page.report(precision_study(), "cmd").splitlines()
            if line.startswith("| ")}
    assert rows["EPE all"].endswith("| bf16 higher |")
    assert rows["D1 all"].endswith("| not shown |")
    assert "| 2.000 | 2.100 | +0.100 [" in rows["EPE all"]


def test_two_single_runs_take_their_interval_from_the_seed_spread():
    spread = by_seed(precision_study(), "fp32")
    rows = {row["measure"]: row for row in precision_page.compare_single_runs(
        metrics(d1=(5.0, 10.0, 4.0), epe=1.0), metrics(d1=(9.0, 10.0, 4.0), epe=1.0), spread)}
    # fp32's D1 all has no spread over the seeds (5.0 each): any difference is shown
    assert rows["D1 all"]["verdict"] == "higher"
    assert rows["EPE all"]["verdict"] == "not shown"  # no difference against a 1 px spread


# --- the decisive study --------------------------------------------------------------------------

SEEDS = [(p, f) for p in (0, 1, 2) for f in (0, 1, 2)]
JITTER = dict(zip(SEEDS, (0.02, -0.01, -0.01, 0.015, -0.02, 0.005, 0.01, -0.005, -0.005)))


def add(study: dict, variant: str, make, sparse: bool = False) -> None:
    """Runs of `variant` for every seed pair: make(jitter, pretraining seed) -> metrics."""
    for (p, f), jitter in JITTER.items():
        study[decisive_plan.main_name(variant, p, f, sparse)] = {"metrics": make(jitter, p)}


def far(value: float, **kwargs) -> dict:
    """Metrics whose 60-80 m and 50-80 m depth EPE (all and fg) is `value`."""
    values = dict.fromkeys(FAR, value)
    return metrics(depth_epe=values, depth_epe_fg=dict(values), **kwargs)


def test_a_consistent_gain_is_shown_and_disagreeing_pretrainings_are_not():
    study = {}
    add(study, "disp", lambda j, p: far(10.0 + j))
    add(study, "disp-depth", lambda j, p: far(8.0 - j))
    add(study, "fgbg", lambda j, p: far(10.0 + (-3.0 if p == 0 else 0.5) + j))
    gain = decisive_findings.compare(study, "disp-depth", "disp", "depth EPE 60-80 m")
    assert gain.by_seed.relative == pytest.approx(-20.0) and gain.verdict == "lower"
    assert gain.by_seed.n == 3 and gain.by_pair.n == 9
    split = decisive_findings.compare(study, "fgbg", "disp", "depth EPE 60-80 m")
    assert split.verdict == "not shown"  # three pretrainings: -3, +0.5, +0.5
    words = decisive_page.comparison("fg/bg", "L_disp", split)
    assert "**not shown to differ**" in words and "3 pretraining seeds" in words
    assert "9 pairs: [" in words


XEON = {**MACHINE, "cpu_model": "Xeon", "cpu_flags": ["avx2", "avx512f", "amx_tile"]}
EPYC = {**MACHINE, "cpu_model": "EPYC", "cpu_flags": ["avx2"]}


def depth_loss_study(on_xeon) -> dict:
    """L_disp and L_disp + L_depth for every seed pair, each run on the Xeon in bf16 where
    on_xeon(name), else on the EPYC in fp32."""
    study = {}
    add(study, "disp", lambda j, p: far(10.0 + j))
    add(study, "disp-depth", lambda j, p: far(8.0 - j))
    for name, entry in study.items():
        entry["run"] = {"machine": XEON if on_xeon(name) else EPYC}
        entry["finetune.json"] = {"precision": "bf16" if on_xeon(name) else "fp32"}
    return study


def test_a_comparison_keeps_the_pairs_of_one_class_the_one_with_most_pretraining_seeds():
    # both variants: seeds 0 and 1 on the EPYC, 2 on the Xeon
    study = depth_loss_study(lambda name: "-p2-" in name)
    gain = decisive_findings.compare(study, "disp-depth", "disp", "depth EPE 60-80 m")
    # every pair is within one class, but the comparison keeps one class: the EPYC's two seeds
    assert sorted(gain.by_seed.by_pretraining) == [0, 1] and gain.by_pair.n == 6
    assert gain.verdict == "too few comparable pairs"
    assert len(gain.left_out) == 3 and all("not the comparison's EPYC (avx2), fp32" in line
                                           for line in gain.left_out)


def test_pairs_are_made_only_within_one_compute_class_and_the_rest_are_named():
    from pipeline.portable import PORTABLE_PINS

    # L_disp on the Xeon; the depth loss: pretraining seed 0 on the Xeon, the others on the EPYC
    study = depth_loss_study(lambda name: name.startswith("disp-p") or "-p0-" in name)
    xeon, epyc = XEON, EPYC
    gain = decisive_findings.compare(study, "disp-depth", "disp", "depth EPE 60-80 m")
    assert gain.by_seed.n == 1 and gain.by_pair.n == 3  # pretraining seed 0's pairs only
    assert len(gain.left_out) == 6
    assert "disp-depth-p1-seed0 (EPYC (avx2), fp32) with disp-p1-seed0 (Xeon (amx_tile), bf16)" \
        in gain.left_out
    words = decisive_page.comparison("L_disp + L_depth", "L_disp", gain)
    assert "Left out, their runs in two compute classes or in another than the comparison's: " \
        "disp-depth-p1-seed0" in words
    # one precision on one class is not enough: bf16 and fp32 on the Xeon are two classes
    for entry in study.values():
        entry["run"]["machine"] = xeon
    assert len(decisive_findings.compare(study, "disp-depth", "disp", "depth EPE 60-80 m")
               .left_out) == 6
    # the portable mode (fp32, the pins held) is one class on every CPU
    for name, entry in study.items():
        pins = dict(PORTABLE_PINS)
        entry["run"]["machine"] = {**(xeon if "-p0-" in name else epyc), "kernel_pins": pins}
        entry["finetune.json"] = {"precision": "fp32"}
    every = decisive_findings.compare(study, "disp-depth", "disp", "depth EPE 60-80 m")
    assert every.by_pair.n == 9 and every.left_out == ()
    # a run without its machine is paired with nothing that names one
    del study["disp-p1-seed1"]["run"]
    assert decisive_findings.left_out(study, "disp-depth", "disp") == [
        "disp-depth-p1-seed1 (portable mode, fp32) with disp-p1-seed1 (class not recorded)"]


def test_the_expected_directions_use_the_pretraining_seeds():
    study = {}
    near = dict.fromkeys(NEAR, 1.0)
    add(study, "disp", lambda j, p: metrics(d1=(5.0 + j, 10.0, 4.0), depth_epe=dict(near)))
    add(study, "disp-depth", lambda j, p: metrics(
        depth_epe={**dict.fromkeys(NEAR, 1.01 + j / 100), **dict.fromkeys(LONG, 8.0)}))
    add(study, "fgbg", lambda j, p: metrics(d1=(5.5 - j, 9.0 - j, 4.0)))
    checks = decisive_findings.expected_directions(study, 0.0)

    def verdict(start):
        return next(v.verdict for v in checks if v.expectation.startswith(start))

    assert verdict("L_disp + L_depth: 60-80 m depth EPE") == "holds"
    assert verdict("L_disp + L_depth: 0-20 m depth EPE") == "holds"
    assert verdict("L_disp + fg/bg (lambda 0): D1 all") == "fails (higher)"
    assert verdict("the fg/bg split (lambda 0) lowers D1 fg") == "holds"


def answer_context(lam=0.0):
    return decisive_page.Context(command="", recipe="decisive", params=None, planned=1, lam=lam,
                                 fg_lam=None, figures={}, mask_stats=None, estimate=None)


def test_the_answer_says_what_each_comparison_shows_on_every_measure():
    study = {}
    # at lambda 0.6 the detector's masks beat the background-matched pixels on D1 fg
    add(study, "fgbg-l06", lambda j, p: far(9.0, d1=(5.0 + j, 9.0 + j, 4.0)))
    add(study, "fgbg-background-matched-l06", lambda j, p: far(9.0, d1=(5.0 - j, 10.0 - j, 4.0)))
    # at lambda 0 they do alike
    add(study, "fgbg", lambda j, p: far(9.0 + j, d1=(5.0 + j, 9.0 + j, 4.0)))
    add(study, "fgbg-background-matched", lambda j, p: far(9.0 - j, d1=(5.0 - j, 9.0 - j, 4.0)))
    answer = decisive_page.section_answer(study, answer_context())
    assert ("the detector's masks against the per-image control (3 pretraining seeds): lower on D1 fg; "
            "not shown on D1 all, D1 bg, the vehicles' depth EPE 50-80 m, the vehicles' "
            "disparity EPE 50-80 m and depth EPE 60-80 m.") in answer
    assert "the detector's masks against the per-image control (3 pretraining seeds): not shown on any " \
        "measure." in answer  # lambda 0
    # at lambda 0.6 the third round plans six more pretraining seeds
    assert "of the 9 pretraining seeds planned, 3 have finished: this may change" in answer
    assert "the oracle's masks against the per-image control: not both finished yet." in answer
    # the oracle's masks at lambda 0.6 no better than the control: it does not replicate it,
    # and no sentence reads a cause into that
    add(study, "fgbg-oracle-l06", lambda j, p: far(9.0, d1=(5.0 - j, 10.0 - j, 4.0)))
    answer = decisive_page.section_answer(study, answer_context())
    assert "the oracle's masks do not replicate the detector's gain over the per-image control on D1 fg" \
        in answer
    assert "depends on" not in answer and "because" not in answer
    # ... and as good as the detector's: both are shown lower
    add(study, "fgbg-oracle-l06", lambda j, p: far(9.0, d1=(5.0 + j, 9.0 + j, 4.0)))
    answer = decisive_page.section_answer(study, answer_context())
    assert "both sources that mark vehicles are shown lower than the per-image control on D1 fg" in answer
    # the pooled control is the third round's, at lambda 0.6 only
    assert "the detector's masks against the pooled control: not both finished yet." in answer
    assert answer.split("At lambda 0:")[1].count("pooled") == 0
    add(study, "fgbg-background-matched-pooled-l06",
        lambda j, p: far(9.0, d1=(5.0 - j, 10.0 - j, 4.0)))
    answer = decisive_page.section_answer(study, answer_context())
    assert ("the detector's masks against the pooled control (3 pretraining seeds): lower on "
            "D1 fg;") in answer
    assert "both sources that mark vehicles are shown lower than the pooled control" in answer
    # the last pretraining seed's runs at lambda 0.6 not yet there: too few for a direction
    last = decisive_plan.THIRD_SEED
    for name in [name for name in study if "-l06-" in name and f"-p{last}-" in name]:
        del study[name]
    answer = decisive_page.section_answer(study, answer_context())
    assert ("- the detector's masks against the per-image control: too few comparable pairs for a "
            "direction (2 pretraining seeds).") in answer
    assert "- of the 9 pretraining seeds planned, 2 have finished: this may change" in answer


def test_a_page_from_crossing_pairs_or_two_pretraining_seeds_shows_no_direction():
    study = {}
    add(study, "fgbg-l06", lambda j, p: far(9.0, d1=(5.0 + j, 8.0 + j, 4.0)))
    add(study, "fgbg-background-matched-l06", lambda j, p: far(9.0, d1=(5.0 - j, 12.0 - j, 4.0)))
    add(study, "fgbg-oracle-l06", lambda j, p: far(9.0, d1=(5.0 + j, 8.0 + j, 4.0)))
    two_seeds = {name: entry for name, entry in study.items()
                 if f"-p{decisive_plan.THIRD_SEED}-" not in name}
    # every control run on another CPU class than its partner
    crossing = {name: {**entry, "run": {"machine": dict(MACHINE, cpu_flags=(
        ["avx2", "avx512f"] if "background-matched" in name else ["avx2"])),
        "params": {"runtime": {"precision": "fp32"}}}} for name, entry in study.items()}
    for runs in (two_seeds, crossing):
        answer = decisive_page.section_answer(runs, answer_context())
        found = decisive_page.section_sources(runs, answer_context(), 0.6,
                                              decisive_findings.WEIGHTED_PAIRS, "sources")
        for text in (answer, found):
            assert "lower on" not in text and "higher on" not in text
            assert "**lower" not in text and "**higher" not in text
    assert "too few comparable pairs" in decisive_page.section_answer(two_seeds, answer_context())
    assert "no pairs in one compute class" in decisive_page.section_answer(crossing,
                                                                          answer_context())


def write_tuning(study: dict, d1_fg) -> None:
    """Tuning runs of both tuning pretraining seeds: D1 all 9 %, D1 fg d1_fg(lambda, seed)."""
    for p in decisive_plan.TUNING_SEEDS:
        for f in decisive_plan.FINETUNE_SEEDS:
            for lam in (0.0, 0.2, 0.4, 0.6, 0.8, 1.0):
                name = f"{decisive_plan.tuning_variant(lam, pretrain_seed=p)}-seed{f}"
                study[name] = {"metrics": metrics(d1=(9.0 + 0.01 * f, d1_fg(lam, p) + 0.01 * f,
                                                      4.0))}


def test_the_lambda_curve_rests_on_both_tuning_seeds():
    study = {}
    write_tuning(study, lambda lam, p: 20 + abs(lam - 0.8) * 5)
    curve = decisive_findings.lambda_curve(study, "D1 fg")
    point = curve["0.8"]
    assert point.seeds == (0, 2) and point.runs == 6 and point.mean == pytest.approx(20.01)
    assert decisive_findings.best_on_curve(curve) == pytest.approx(0.8)
    beaten = decisive_findings.against_best(study, "D1 fg", 0.8)
    # +4 points on every seed, but two pretraining seeds give no direction
    assert beaten[0.0].mean == pytest.approx(4.0)
    assert beaten[0.0].verdict == "too few comparable pairs"
    assert curve["disp"] is None


def test_the_fg_lambda_part_is_retired_while_the_curve_does_not_identify_its_lambda():
    study = {}
    write_tuning(study, lambda lam, p: 20 + abs(lam - 0.8) * 5)  # lowest at 0.8, two seeds
    assert not decisive_findings.lambda_identified(study, "D1 fg", 0.8)
    reason = fg_lambda_retired(study, 0.8)
    assert reason.startswith("its lambda, 0.8, has the lowest mean D1 fg")
    assert fg_lambda_retired(study, None) is None  # not known yet: nothing to retire
    planned = decisive_plan.experiments(decisive_plan.PARTS, 0.0, fg_lam=0.8)
    assert any("-l08-" in name for name, _ in planned)  # the part the face leaves out


def test_the_lambda_section_names_the_pretraining_seeds_its_runs_came_from():
    study = {}
    write_tuning(study, lambda lam, p: 20 + abs(lam - 0.8) * 5)
    context = decisive_page.Context(command="", recipe="decisive", params=None, planned=1,
                                      lam=0.0, fg_lam=None, figures={}, mask_stats=None,
                                      estimate=None)
    both = decisive_page.section_lambda(study, context)
    assert "pretrainings of seeds 0, 2;" in both and "(2, 6)" in both
    for name in [name for name in study if "-p2-" in name and not name.endswith("seed0")]:
        del study[name]  # the third seed's pretraining with one of its three finetunings
    partial = decisive_page.section_lambda(study, context)
    assert "pretrainings of seeds 0, 2;" in partial and "(2, 4)" in partial
    for name in [name for name in study if "-p2-" in name]:
        del study[name]
    first = decisive_page.section_lambda(study, context)
    assert "pretrainings of seed 0 (seed 2 planned, not run yet);" in first and "(1, 3)" in first


def test_the_cost_section_times_each_machine_of_a_round_apart():
    # one round on two CPUs of one name: a step time averaged over both would describe neither
    def entry(generation, step_seconds):
        machine = {**MACHINE, "cpu_generation": generation} if generation else MACHINE
        return {"run": {"seconds": 3600, "machine": machine},
                "pretrain.json": {"seconds": 1000 * step_seconds, "steps": 1000},
                "finetune.json": {"seconds": 120}}
    study = {"tune-p2-disp-seed0": entry("family 25 model 1", 0.6),
             "tune-p2-disp-seed1": entry("family 25 model 1", 0.6),
             "fgbg-p2-seed0": entry(None, 0.2)}
    context = decisive_page.Context(command="", recipe="decisive", params=None, planned=1,
                                      lam=0.0, fg_lam=None, figures={}, mask_stats=None,
                                      estimate=None)
    lines = decisive_page.section_cost(study, context).splitlines()
    newer = next(line for line in lines if "(family 25 model 1)" in line)
    older = next(line for line in lines if "on Some CPU, 2 cores" in line)
    assert "a mean 0.600 s per pretraining step" in newer and "2 exported runs" in newer
    assert "a mean 0.200 s per pretraining step" in older and "1 exported runs" in older
    assert any("name the CPU by its model name only" in line for line in lines)
    del study["fgbg-p2-seed0"]
    assert "model name only" not in decisive_page.section_cost(study, context)
    # a third-round run in the portable mode: no phase times; one exported by a runner that
    # began while it ran: no wall time either, and the round's sum says so
    machine = {**MACHINE, "cpu_generation": "family 25 model 17"}
    study["fgbg-l06-p3-seed0"] = {"run": {"seconds": None, "machine": machine}}
    study["fgbg-l06-p4-seed0"] = {"run": {"seconds": 1800, "machine": machine}}
    third = next(line for line in decisive_page.section_cost(study, context).splitlines()
                 if line.startswith("- The third round"))
    assert ("no phase times (the metrics hold none, so that they repeat bit for bit); its 2 "
            "exported runs (1 of them not timed, and not in that) took 0.5 h of wall time, a mean "
            "30 min a run") in third
    del study["fgbg-l06-p4-seed0"]
    third = next(line for line in decisive_page.section_cost(study, context).splitlines()
                 if line.startswith("- The third round"))
    assert third.endswith("its 1 exported runs were not timed (run.json).")


def test_bin_rows_give_disparity_beyond_80_m_and_depth_inside():
    study = {}
    add(study, "disp", lambda j, p: metrics(epe_by_depth={"80-inf": 2.0 + j}))
    add(study, "disp-depth", lambda j, p: metrics(epe_by_depth={"80-inf": 2.5 + j}))
    rows = {r.bin: r for r in decisive_findings.bin_rows(study, "disp-depth")}
    assert rows["80-inf"].depth is None
    assert rows["80-inf"].disparity.relative == pytest.approx(25.0)
    assert rows["60-70"].depth.mean == pytest.approx(0.0) and rows["60-70"].pixels_fg == 10


def test_the_decisive_page_draws_its_figures_and_counts_the_runs(tmp_path):
    study = {}
    add(study, "disp", lambda j, p: far(10.0 + j))
    add(study, "disp-depth", lambda j, p: far(8.0 - j))
    add(study, "fgbg-l06", lambda j, p: far(9.0 + j))
    add(study, "fgbg-background-matched-l06", lambda j, p: far(9.5 - j))
    for entry in study.values():
        entry["run"] = {"seconds": 100, "machine": MACHINE}
        entry["finetune.json"] = {"precision": "fp32"}  # one compute class: all paired
    assert decisive_figures.draw_bins(study, 0.0, tmp_path / "bins.png")
    assert decisive_figures.draw_controls(study, 0.0, tmp_path / "controls.png")
    assert not decisive_figures.draw_lambda(study, tmp_path / "lambda.png")  # no tuning run yet
    context = decisive_page.Context(command="cmd", recipe="decisive", params=None,
                                      planned=200, lam=0.0, fg_lam=None,
                                      figures={"bins": "figures/bins.png"}, mask_stats=None,
                                      estimate=None)
    page = decisive_page.render(context, study)
    assert f"in progress: {len(study)} of the 200 runs" in page
    assert "![per-bin change](figures/bins.png)" in page
    assert "*(lambda curve: no figure yet, its runs have not finished)*" in page


def test_a_stopped_study_says_why_and_which_runs_it_did_not_make():
    study = {}
    add(study, "fgbg", lambda j, p: far(9.0 + j, d1=(5.0 + j, 9.0 + j, 4.0)))
    # the control at lambda 0 from one pretraining seed only, nothing at lambda 0.8
    add(study, "fgbg-background-matched", lambda j, p: far(9.0 - j, d1=(5.0 - j, 9.0 - j, 4.0)))
    for name in [name for name in study if name.startswith("fgbg-background-matched-")
                 and "-p0-" not in name]:
        del study[name]
    for entry in study.values():
        entry["run"] = {"seconds": 100, "machine": MACHINE}
        entry["finetune.json"] = {"precision": "fp32"}  # one compute class: all paired
    not_run = ("fgbg-background-matched-p1-seed0", "fgbg-l08-p0-seed0", "fgbg-l08-p0-seed1",
               "fgbg-oracle-l08-p2-seed2")
    context = decisive_page.Context(command="cmd", recipe="decisive", params=None,
                                      planned=len(study) + len(not_run), lam=0.0, fg_lam=0.8,
                                      figures={}, mask_stats=None, estimate=None,
                                      stopped="its budget ran out", not_run=not_run)
    page = decisive_page.render(context, study)
    assert (f"The study stopped before the end of its plan: its budget ran out. {len(study)} of "
            f"the {len(study) + len(not_run)} runs planned have finished") in page
    assert ("not run: L_disp + fg/bg (detector masks), lambda 0.8: 2 runs; L_disp + fg/bg "
            "(oracle masks), lambda 0.8: 1 run; L_disp + fg/bg (background-matched pixels), "
            "lambda 0: 1 run.") in page
    assert "in progress" not in page and " yet" not in page.split("## Design")[0]
    assert "At lambda 0.8: not both run before the study stopped, for each of the " \
           "comparisons." in page
    assert "At lambda 0:\n\n- the detector's masks against the per-image control: too few comparable " \
           "pairs for a direction (1 pretraining seed)." in page
    assert "## The mask sources at the lambda of lowest D1 fg (0.8)\n\nNo paired runs: the " \
           "study stopped before they were made." in page


# --- what each mask source marks ----------------------------------------------------------------

def test_the_mask_statistics_tell_vehicles_from_background(tmp_path):
    root = tmp_path / "data"
    render_dataset(root, SynthConfig(num_images=3, seed=4, height=64, width=160), progress=False)
    reader = make_reader("kitti2015", root)
    (tmp_path / "split.txt").write_text("\n".join(reader.ids) + "\n")
    # a "detector" that marks exactly the true vehicles
    entries = {image_id: MaskEntry(mask=np.asarray(reader.load(image_id).foreground, bool),
                                   boxes=np.zeros((0, 4)), scores=np.zeros(0), labels=np.zeros(0))
               for image_id in reader.ids}
    write_mask_store(tmp_path / "masks.h5", entries,
                     cache_attrs("test", "hash", 0.2, 0.5, ["car"], "vehicles"))
    data = {"kind": "kitti2015", "root": "data", "train_split": "split.txt", "options": {}}
    stats = mask_source_stats(tmp_path, data, tmp_path / "masks.h5")
    sources = stats["sources"]
    assert sources["detector"]["on_vehicles_share"] == pytest.approx(100.0)
    assert sources["oracle"]["iou_with_vehicles"] == pytest.approx(1.0)
    assert sources["background-matched"]["on_vehicles_share"] == 0.0
    assert 0 < stats["chance_on_vehicles_share"] < 100
    # drawn from all pixels at the vehicles' depths, most of them are the vehicles again
    assert sources["depth-matched-any"]["on_vehicles_share"] > stats["chance_on_vehicles_share"]
    # the depth match, measured: the detector against itself is exact; the depth-matched
    # sources sit near it, the shuffled masks (other images' masks) further away
    assert sources["detector"]["depth_tv_distance"] == 0.0
    assert sources["detector"]["far_band_per_detector_pixel"] in (1.0, None)
    for source in ("background-matched", "depth-matched-any", "shuffled"):
        assert 0.0 <= sources[source]["depth_tv_distance"] <= 1.0
    assert sources["depth-matched-any"]["depth_tv_distance"] <= \
        sources["shuffled"]["depth_tv_distance"]


def test_the_depth_match_counts_the_near_pixels_and_the_far_band():
    detector = np.array([2.0, 3.0, 12.0, 55.0, 60.0, 90.0])
    control = np.array([12.0, 12.0, 15.0, 55.0, 58.0, 70.0, 95.0, 99.0])
    match = depth_match(control, detector)
    assert match["depth_near_share"] == 0.0  # none nearer than 5 m
    assert depth_match(detector, detector)["depth_near_share"] == pytest.approx(100 * 2 / 6)
    assert match["far_band_per_detector_pixel"] == pytest.approx(3 / 2)
    assert match["beyond_80_per_detector_pixel"] == pytest.approx(2 / 1)
    # shares per 10 m bin: detector 0-10 1/2, 10-20 1/6, 50-60 1/6... control 0, 3/8, ...
    assert 0 < match["depth_tv_distance"] < 1
    assert depth_match(detector, detector)["depth_tv_distance"] == 0.0


# --- the command ---------------------------------------------------------------------------------

def test_the_report_command_names_a_missing_study_and_recipe(tmp_path):
    def report(*args):
        return subprocess.run([sys.executable, "scripts/report.py", *args], cwd=PROJECT,
                              capture_output=True, text=True, check=False)
    missing = report("ablations", "--recipe", "no-such-recipe", "--out", str(tmp_path / "R.md"))
    assert missing.returncode != 0 and "no run in results/ablation/no-such-recipe" in missing.stderr
    empty = report("precision", "--recipe", "no-such-recipe", "--out", str(tmp_path / "P.md"))
    assert empty.returncode != 0 and "no-such-recipe holds no fp32-seed<N>" in empty.stderr
