"""study.analysis (and the names of study.experiments it finds runs by) on small hand-made
records, whose every expected number can be worked out by hand."""

import json
import statistics

import pytest

from study import analysis, experiments, report_text

ALL_BINS = (*analysis.BINS, analysis.BEYOND)


def metrics(d1=(5.0, 10.0, 4.0), epe=1.0, depth=1.0, bias=0.0, pixels=100, **bins) -> dict:
    """An evaluate.json: D1 all/fg/bg, EPE all, and `depth` (m) / `bias` / `pixels` in every
    depth bin; `bins` sets single bins, e.g. depth_epe={"50-60": 3.0}."""
    record = {
        "images": 2,
        "d1": dict(zip(("all", "fg", "bg"), d1)),
        "epe": {"all": epe, "fg": epe, "bg": epe},
        "depth_epe": dict.fromkeys(ALL_BINS, depth),
        "depth_median": dict.fromkeys(ALL_BINS, depth),
        "depth_bias": dict.fromkeys(ALL_BINS, bias),
        "depth_pixels": dict.fromkeys(ALL_BINS, pixels),
    }
    for key, values in bins.items():
        record[key].update(values)
    return record


def study_of(**runs) -> dict:
    """A study as read_study gives it, from name=metrics (names with '-' written as '_')."""
    return {name.replace("_", "-"): {"metrics": m} for name, m in runs.items()}


# --- pooling and means ---------------------------------------------------------------------------

def test_pooled_weights_each_bin_by_its_pixels():
    m = metrics(depth_epe={"50-60": 2.0, "60-70": 6.0, "70-80": 10.0},
                depth_pixels={"50-60": 1, "60-70": 3, "70-80": 0})
    assert analysis.pooled(m, "depth_epe", analysis.FAR) == pytest.approx((2 + 18) / 4)
    # not the mean of the bins' means (6.0), and an empty bin adds nothing
    assert analysis.pooled(m, "depth_epe", ("70-80",)) is None  # no pixel at all
    m["depth_epe"]["60-70"] = None
    assert analysis.pooled(m, "depth_epe", analysis.FAR) is None  # a bin without a value


def test_mean_metrics_is_the_seed_mean_with_missing_values_kept_missing():
    runs = {0: metrics(d1=(4.0, 8.0, 2.0), depth_epe={"80-inf": None}),
            1: metrics(d1=(6.0, 12.0, 4.0))}
    mean = analysis.mean_metrics(runs)
    assert mean["d1"] == {"all": 5.0, "fg": 10.0, "bg": 3.0}
    assert mean["depth_epe"]["80-inf"] is None and mean["depth_epe"]["0-10"] == 1.0
    assert mean["images"] == 2  # a scalar is copied, not averaged
    assert analysis.mean_metrics({}) is None


def test_mean_sd_over_seeds():
    runs = {0: metrics(epe=1.0), 1: metrics(epe=2.0), 2: metrics(epe=6.0)}
    measure = analysis.MEASURES["EPE all (px)"]
    assert analysis.mean_sd(runs, measure) == (3.0, pytest.approx(statistics.stdev([1, 2, 6])))
    assert analysis.mean_sd({0: metrics(epe=1.0)}, measure) == (1.0, None)
    assert analysis.mean_sd({}, measure) is None


def test_relative_change():
    assert analysis.relative(9.0, 10.0) == pytest.approx(-10.0)
    assert analysis.relative(1.0, 0.0) is None and analysis.relative(None, 1.0) is None


# --- runs by name --------------------------------------------------------------------------------

def test_seeds_of_tells_a_variant_from_one_whose_name_starts_alike():
    study = study_of(disp_seed0=metrics(epe=1.0), disp_seed12=metrics(epe=2.0),
                     disp_depth_seed0=metrics(epe=3.0), disp_seedX=metrics(epe=4.0))
    assert {s: m["epe"]["all"] for s, m in analysis.seeds_of(study, "disp").items()} == {
        0: 1.0, 12: 2.0}
    assert list(analysis.seeds_of(study, "disp-depth")) == [0]


def test_run_names_round_trip():
    assert experiments.run_name("fgbg-l06", 2) == "fgbg-l06-seed2"
    assert experiments.seed_of("fgbg-l06-seed2", "fgbg-l06") == 2
    assert experiments.seed_of("fgbg-l06-beta03-seed0", "fgbg-l06") is None
    assert experiments.lambda_name(0.0) == "fgbg-l0" and experiments.lambda_name(1.0) == "fgbg-l1"
    assert experiments.sweep_name({"loss.depth_max": 200.0}, 0) == "fgbg-l06-depthmax200-seed0"


def test_lambda_points_are_the_first_seeds_runs_in_lambda_order():
    study = study_of(fgbg_l1_seed0=metrics(epe=1.0), fgbg_l02_seed0=metrics(epe=0.2),
                     fgbg_l02_seed1=metrics(epe=9.0))
    assert [(lam, m["epe"]["all"]) for lam, m in analysis.lambda_points(study)] == [
        (0.2, 0.2), (1.0, 1.0)]


def test_only_keeps_the_named_runs_and_names_the_unknown_ones():
    planned = experiments.experiments(("variants",), [0])
    assert [name for name, _ in experiments.only(planned, ["fgbg-l06-seed0"])] == [
        "fgbg-l06-seed0"]
    with pytest.raises(ValueError, match="^depth-seed0 nope$"):
        experiments.only(planned, ["nope", "depth-seed0", "disp-seed0"])


def test_a_runs_own_overrides_win_over_the_profiles():
    planned = experiments.with_profile([("disp-seed1", {"finetune.seed": 1})],
                                       {"finetune.seed": 0, "finetune.epochs": 10})
    assert planned == [("disp-seed1", {"finetune.seed": 1, "finetune.epochs": 10})]


# --- paired differences --------------------------------------------------------------------------

def test_paired_difference_is_per_seed_on_the_seeds_both_have():
    study = study_of(disp_seed0=metrics(epe=2.0), disp_seed1=metrics(epe=4.0),
                     disp_seed2=metrics(epe=9.0),  # no disp-depth run of seed 2: left out
                     disp_depth_seed0=metrics(epe=1.5), disp_depth_seed1=metrics(epe=3.0),
                     disp_depth_seed3=metrics(epe=0.1))  # no L_disp of seed 3: left out
    p = analysis.paired(study, "disp-depth", analysis.MEASURES["EPE all (px)"])
    assert p.seeds == [0, 1]
    assert p.diffs == [-0.5, -1.0]
    assert p.base == 3.0 and p.mean == -0.75
    assert p.sd == pytest.approx(statistics.stdev([-0.5, -1.0]))
    assert p.relative == pytest.approx(-25.0)


def test_paired_difference_of_one_seed_has_no_spread_and_none_without_a_pair():
    study = study_of(disp_seed0=metrics(epe=2.0), depth_seed0=metrics(epe=3.0))
    p = analysis.paired(study, "depth", analysis.MEASURES["EPE all (px)"])
    assert p.diffs == [1.0] and p.sd is None and p.relative == pytest.approx(50.0)
    assert analysis.paired(study, "disp-depth", analysis.MEASURES["EPE all (px)"]) is None


def test_paired_difference_skips_seeds_without_the_measure():
    no_far_pixels = {b: 0 for b in analysis.FAR}
    study = study_of(disp_seed0=metrics(depth=2.0), disp_seed1=metrics(depth=2.0),
                     disp_depth_seed0=metrics(depth=1.0, depth_pixels=no_far_pixels),
                     disp_depth_seed1=metrics(depth=1.5))
    p = analysis.paired(study, "disp-depth", analysis.MEASURES["depth EPE 50-80 m (m)"])
    assert p.seeds == [1] and p.diffs == [-0.5]


# --- expected directions -------------------------------------------------------------------------

def checks_by_name(study: dict) -> dict[str, analysis.Check]:
    return {check.expectation: check for check in analysis.expectations(study)}


def test_far_range_gain_holds_only_at_minus_15_percent_or_better():
    far = dict.fromkeys(analysis.FAR, 8.0)
    study = study_of(disp_seed0=metrics(depth=10.0), disp_seed1=metrics(depth=10.0),
                     disp_depth_seed0=metrics(depth=10.0, depth_epe=far),  # -20 % at 50-80 m
                     disp_depth_seed1=metrics(depth=10.0, depth_epe=far),
                     fgbg_l06_seed0=metrics(depth=9.0), fgbg_l06_seed1=metrics(depth=9.0))
    checks = checks_by_name(study)
    depth = checks["L_disp + L_depth: 50-80 m depth EPE -15 % or better"]
    assert depth.holds and depth.measured == "-20.0 % (2 seed(s))"
    split = checks["L_disp + lambda fg/bg (lambda 0.6): 50-80 m depth EPE -15 % or better"]
    assert not split.holds and split.measured == "-10.0 % (2 seed(s))"
    # 0-20 m: unchanged for the depth loss, -10 % for the split: both within +5 %
    assert checks["L_disp + L_depth: 0-20 m depth EPE within +5 %"].holds


def test_near_range_cost_above_5_percent_does_not_hold():
    near = dict.fromkeys(analysis.NEAR, 1.06)
    study = study_of(disp_seed0=metrics(depth=1.0),
                     disp_depth_seed0=metrics(depth=1.0, depth_epe=near))
    check = checks_by_name(study)["L_disp + L_depth: 0-20 m depth EPE within +5 %"]
    assert not check.holds and check.measured == "+6.0 % (1 seed(s))"


def test_foreground_check_compares_seed_means_over_common_seeds():
    study = study_of(disp_seed0=metrics(d1=(5, 12.0, 4)), disp_seed1=metrics(d1=(5, 14.0, 4)),
                     disp_depth_seed0=metrics(d1=(5, 11.0, 4)),
                     fgbg_l06_seed0=metrics(d1=(5, 11.5, 4)), fgbg_l06_seed1=metrics(d1=(5, 12.5, 4)))
    checks = checks_by_name(study)
    unsplit = checks["fg/bg split lowers foreground D1 against L_disp + L_depth"]
    assert not unsplit.holds and unsplit.measured == "11.00 -> 11.50 % (1 seed(s))"  # seed 0 only
    baseline = checks["fg/bg split lowers foreground D1 against L_disp"]
    assert baseline.holds and baseline.measured == "13.00 -> 12.00 % (2 seed(s))"


def test_sgbm_check_needs_both_and_compares_the_seed_mean():
    study = study_of(fgbg_l06_seed0=metrics(d1=(6.0, 9, 5), epe=1.0),
                     fgbg_l06_seed1=metrics(d1=(8.0, 9, 5), epe=5.0))
    assert analysis.expectations(study) == []  # no SGBM, no L_disp: nothing to check
    study["sgbm"] = {"metrics": metrics(d1=(14.0, 9, 5), epe=2.5)}
    checks = checks_by_name(study)
    d1 = checks["learned (L_disp + lambda fg/bg) beats SGBM on D1 all"]
    assert d1.holds and d1.measured == "7.00 vs 14.00 %"
    epe = checks["learned (L_disp + lambda fg/bg) beats SGBM on EPE all"]
    assert not epe.holds and epe.measured == "3.00 vs 2.50 px"


# --- training --------------------------------------------------------------------------------------

def test_late_trend_is_the_fitted_change_over_the_last_epochs():
    # the last 5 of 7 epochs fall by 0.1 per epoch: -0.4 along the line against a mean of 0.8
    epochs = list(enumerate([5.0, 3.0, 1.0, 0.9, 0.8, 0.7, 0.6], start=1))
    assert analysis.late_trend(epochs) == pytest.approx(-50.0)
    assert analysis.late_trend(epochs[:2]) is None  # too few epochs to fit a trend


@pytest.mark.parametrize(("milestones", "inside"), [([8], True), ([6], True), ([5], False),
                                                    ([10], False), ([], False), ([2, 9], True)])
def test_lr_drop_in_the_trend_window(milestones, inside):
    # 10 epochs: the window is epochs 6-10; a drop after epoch 5 comes before it
    assert analysis.lr_drop_in_window({"epochs": 10, "milestones": milestones}) is inside


# --- cost and machine ------------------------------------------------------------------------------

MACHINE = {"cpu_model": "Some CPU", "cpu_count": 2, "torch": "2.14.1", "torch_threads": 2,
           "cpu_flags": ["avx2"], "device": "cpu"}


def test_cost_is_taken_from_the_run_records():
    study = {"pretrained": {"metrics": metrics(), "pretrain.json": {"seconds": 600}},
             "disp-seed0": {"metrics": metrics(), "run": {"seconds": 120},
                            "finetune.json": {"seconds": 60}},
             "disp-seed1": {"metrics": metrics(), "run": {"seconds": 240},
                            "finetune.json": {"seconds": 180}},
             "disp-seed2": {"metrics": metrics(), "run": {"seconds": 600},
                            "finetune.json": {"seconds": 300}}}
    assert analysis.cost_of(study) == analysis.Cost(pretrain=10.0, experiment=4.0, finetune=3.0,
                                                   experiments=3)
    assert analysis.cost_of(study_of(sgbm=metrics())) == analysis.Cost(None, None, None, 0)


def test_machines_come_from_the_records_and_old_records_say_none():
    old = {"depth-seed0": {"metrics": metrics(), "run": {"seconds": 1}}}
    assert analysis.machines_of(old) == ([], 1)
    assert report_text.machine_words(old) == " (the run records do not name the machine)"
    new = {name: {"metrics": metrics(), "run": {"seconds": 1, "machine": MACHINE}}
           for name in ("disp-seed0", "disp-seed1")}
    other = {**MACHINE, "cpu_model": "Other CPU"}
    new["disp-seed2"] = {"metrics": metrics(), "run": {"seconds": 1, "machine": other}}
    labels, unrecorded = analysis.machines_of(new)
    assert labels == ["Some CPU, 2 cores, torch 2.14.1, 2 threads",
                      "Other CPU, 2 cores, torch 2.14.1, 2 threads"] and unrecorded == 0
    assert report_text.machine_words(new) == f" on {labels[0]}; {labels[1]}"
    assert report_text.machine_words({**new, **old}) == (
        f" on {labels[0]}; {labels[1]} (1 run(s) without a machine record)")


# --- reading -----------------------------------------------------------------------------------------

def test_read_study_reads_each_finished_runs_records(tmp_path):
    run = tmp_path / "disp-seed0"
    run.mkdir()
    (run / "evaluate.json").write_text(json.dumps(metrics(epe=1.25)))
    (run / "run.json").write_text(json.dumps({"seconds": 7, "machine": MACHINE}))
    (run / "finetune_disp_per_epoch.tsv").write_text("timestamp\tstep\tdisp\n0\t1\t2.5\n0\t2\t1.5\n")
    (tmp_path / "unfinished").mkdir()  # no evaluate.json: not a run yet
    study = analysis.read_study(tmp_path)
    assert list(study) == ["disp-seed0"]
    entry = study["disp-seed0"]
    assert entry["metrics"]["epe"]["all"] == 1.25 and entry["run"]["machine"] == MACHINE
    assert entry["finetune_disp_per_epoch.tsv"] == [(1, 2.5), (2, 1.5)]
    assert analysis.read_study(tmp_path / "nothing") == {}


# --- intervals and the precision study -------------------------------------------------------------

def test_t_interval_of_three_seeds_uses_two_degrees_of_freedom():
    low, high = analysis.t_interval([1.0, 2.0, 3.0])
    half = 4.303 * 1.0 / 3 ** 0.5  # sd 1, n 3
    assert (low, high) == (pytest.approx(2.0 - half), pytest.approx(2.0 + half))
    assert analysis.t_interval([1.0]) is None


def test_paired_takes_another_baseline():
    study = study_of(fp32_seed0=metrics(epe=1.0), bf16_seed0=metrics(epe=1.5),
                     fp32_seed1=metrics(epe=2.0), bf16_seed1=metrics(epe=2.1))
    pair = analysis.paired(study, "bf16", analysis.MEASURES["EPE all (px)"], baseline="fp32")
    assert pair.seeds == [0, 1] and pair.diffs == pytest.approx([0.5, 0.1])
    assert pair.base == pytest.approx(1.5)


def test_precision_report_says_not_shown_where_the_interval_holds_zero():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "precision_report.py"
    spec = importlib.util.spec_from_file_location("precision_report", path)
    precision_report = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(precision_report)
    # EPE: bf16 higher by 0.1 in every seed (shown); D1 all: +1, -1, +0.5 (not shown)
    study = study_of(fp32_seed0=metrics(d1=(5.0, 10.0, 4.0), epe=1.0),
                     bf16_seed0=metrics(d1=(6.0, 10.0, 4.0), epe=1.1),
                     fp32_seed1=metrics(d1=(5.0, 10.0, 4.0), epe=2.0),
                     bf16_seed1=metrics(d1=(4.0, 10.0, 4.0), epe=2.1),
                     fp32_seed2=metrics(d1=(5.0, 10.0, 4.0), epe=3.0),
                     bf16_seed2=metrics(d1=(5.5, 10.0, 4.0), epe=3.1001))
    rows = {line.split(" | ")[0].lstrip("| "): line
            for line in precision_report.report(study).splitlines() if line.startswith("| ")}
    assert rows["EPE all (px)"].endswith("| shown: bf16 higher |")
    assert rows["D1 all (%)"].endswith("| not shown |")
    assert "| 2.000 | 2.100 | +0.100 |" in rows["EPE all (px)"]
