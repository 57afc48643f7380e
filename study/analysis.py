"""The study's numbers: its metrics records read into plain data, and what docs/RESULTS-<profile>.md says
of them computed from that data: seed means, pixel-weighted pools of depth bins, paired
differences against L_disp, the late trend of a training loss, the expected directions
checked, the cost and the machine of the runs.

A study is a dict run name -> entry, as `read_study` returns it; an entry holds "metrics" (the
run's evaluate.json: per-bin dicts and all/fg/bg dicts), "run" (its run.json: params, seconds,
machine) where there is one, and the per-epoch L_disp of its training as (epoch, value) rows.
Everything below only reads; nothing writes a file or draws.
"""

from __future__ import annotations

import csv
import json
import math
import statistics
from dataclasses import dataclass
from pathlib import Path

from pipeline.machine import machine_label
from study.experiments import (
    BASELINE,
    LABELS,
    LAMBDA_GRID,
    PAPER_LAMBDA,
    lambda_name,
    run_name,
    seed_of,
)

BINS = ("0-10", "10-20", "20-30", "30-40", "40-50", "50-60", "60-70", "70-80")
BEYOND = "80-inf"
# pooled ranges of the expectations: near (0-20 m) and far (50-80 m)
NEAR, MIDDLE, FAR = ("0-10", "10-20"), ("20-30", "30-40", "40-50"), ("50-60", "60-70", "70-80")
# epochs of the convergence check: is L_disp still falling over the last ones?
CONVERGENCE_EPOCHS = 5


# --- reading the records -----------------------------------------------------------------------

def read_study(folder: Path) -> dict[str, dict]:
    """name -> {"metrics", "run", ...} of every finished experiment (and pretrained, sgbm) of a
    results/ablation/<profile>/ folder; empty when it holds none."""
    study = {}
    for path in sorted(folder.glob("*/evaluate.json")):
        entry = {"metrics": json.loads(path.read_text())}
        run_file = path.parent / "run.json"
        if run_file.is_file():
            entry["run"] = json.loads(run_file.read_text())
        for name in ("finetune_disp_per_epoch.tsv", "pretrain_disp_per_epoch.tsv"):
            if (path.parent / name).is_file():
                entry[name] = read_loss(path.parent / name, "disp")
        for name in ("pretrain.json", "finetune.json", "pretrained_evaluate.json"):
            if (path.parent / name).is_file():
                entry[name] = json.loads((path.parent / name).read_text())
        study[path.parent.name] = entry
    return study


def read_loss(path: Path, column: str) -> list[tuple[int, float]]:
    """(step, value) rows of a DVCLive .tsv log."""
    with path.open() as handle:
        return [(int(row["step"]), float(row[column]))
                for row in csv.DictReader(handle, delimiter="\t")]


# --- picking runs ------------------------------------------------------------------------------

def runs_of(study: dict) -> list[dict]:
    """The run.json records of a study's experiments (pretrained/ and sgbm/ have none)."""
    return [entry["run"] for entry in study.values() if "run" in entry]


def params_of(study: dict) -> dict | None:
    """The params the study's runs ran with (the first run's; a profile's runs differ only in
    their loss and seed), None when no run has a record."""
    runs = runs_of(study)
    return runs[0]["params"] if runs else None


def seeds_of(study: dict, variant: str) -> dict[int, dict]:
    """seed -> metrics of `variant`'s runs named <variant>-seed<N>."""
    seeds = {}
    for name, entry in study.items():
        seed = seed_of(name, variant)
        if seed is not None:
            seeds[seed] = entry["metrics"]
    return seeds


def metrics_of(study: dict, name: str) -> dict | None:
    """The metrics of the run called `name`, None when it has not run."""
    return study.get(name, {}).get("metrics")


def lambda_points(study: dict) -> list[tuple[float, dict]]:
    """(lambda, metrics) of the lambda curve's runs done so far (first seed), by lambda."""
    return [(lam, study[run_name(lambda_name(lam), 0)]["metrics"]) for lam in LAMBDA_GRID
            if run_name(lambda_name(lam), 0) in study]


# --- measures ----------------------------------------------------------------------------------

def pooled(metrics: dict, key: str, bins) -> float | None:
    """A per-bin mean of all pixels (`key`: depth_epe, depth_bias, ...) pooled over several
    bins, weighted by their pixel counts; None when the bins hold no pixel or a bin no value."""
    counts = metrics["depth_pixels"]
    total = sum(counts[b] for b in bins)
    if total == 0 or any(metrics[key][b] is None for b in bins):
        return None
    return sum(metrics[key][b] * counts[b] for b in bins) / total


# the scalar measures of the paired-difference table: (label, function of a metrics dict)
MEASURES = {
    "D1 all (%)": lambda m: m["d1"]["all"],
    "D1 fg (%)": lambda m: m["d1"]["fg"],
    "D1 bg (%)": lambda m: m["d1"]["bg"],
    "EPE all (px)": lambda m: m["epe"]["all"],
    "depth EPE 0-20 m (m)": lambda m: pooled(m, "depth_epe", NEAR),
    "depth EPE 20-50 m (m)": lambda m: pooled(m, "depth_epe", MIDDLE),
    "depth EPE 50-80 m (m)": lambda m: pooled(m, "depth_epe", FAR),
    "depth bias 50-80 m (m)": lambda m: pooled(m, "depth_bias", FAR),
    "depth EPE > 80 m (m)": lambda m: m["depth_epe"][BEYOND],
    "depth bias > 80 m (m)": lambda m: m["depth_bias"][BEYOND],
}


def mean_metrics(runs: dict[int, dict]) -> dict | None:
    """The seed-mean of every per-bin and all/fg/bg value of `runs` (None when no run; a value
    is None where any run's is)."""
    if not runs:
        return None
    first = next(iter(runs.values()))
    mean = {}
    for key, value in first.items():
        if isinstance(value, dict):
            mean[key] = {k: (statistics.fmean(r[key][k] for r in runs.values())
                             if all(r[key][k] is not None for r in runs.values()) else None)
                         for k in value}
        else:
            mean[key] = value
    return mean


def mean_sd(runs: dict[int, dict], measure) -> tuple[float, float | None] | None:
    """The mean of `measure` over `runs` and its sample standard deviation (None for one run);
    None when there is no run or a run lacks the measure."""
    values = [measure(m) for m in runs.values()]
    if not values or None in values:
        return None
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else None


def relative(new: float | None, old: float | None) -> float | None:
    """The change from `old` to `new` in % of `old` (None when either is missing or old is 0)."""
    return None if new is None or old is None or old == 0 else 100.0 * (new - old) / old


# --- paired differences ------------------------------------------------------------------------

@dataclass(frozen=True)
class Paired:
    """A variant minus L_disp, seed by seed."""

    seeds: list[int]        # the seeds with both runs
    diffs: list[float]      # variant - L_disp, one per seed
    base: float             # L_disp's mean over those seeds
    mean: float             # the mean difference
    sd: float | None        # its sample standard deviation (None for one seed)
    relative: float | None  # the mean difference in % of L_disp's mean


def paired(study: dict, variant: str, measure, baseline: str = BASELINE) -> Paired | None:
    """`variant` minus `baseline` (L_disp), seed by seed (runs of one seed share the pretrained
    model and the finetuning crops). None when no seed has both runs with the measure."""
    base, runs = seeds_of(study, baseline), seeds_of(study, variant)
    common = [s for s in sorted(set(runs) & set(base))
              if measure(runs[s]) is not None and measure(base[s]) is not None]
    if not common:
        return None
    diffs = [measure(runs[s]) - measure(base[s]) for s in common]
    base_mean = statistics.fmean(measure(base[s]) for s in common)
    mean = statistics.fmean(diffs)
    return Paired(seeds=common, diffs=diffs, base=base_mean, mean=mean,
                  sd=statistics.stdev(diffs) if len(diffs) > 1 else None,
                  relative=relative(base_mean + mean, base_mean))


# two-sided 95 % quantiles of Student's t by degrees of freedom (a statistical table)
T_QUANTILE_95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365,
                 8: 2.306, 9: 2.262, 10: 2.228}


def t_interval(diffs: list[float]) -> tuple[float, float] | None:
    """The 95 % t confidence interval of the mean of `diffs` (seeds as the sample); None for
    fewer than two values or more than the table holds."""
    if len(diffs) < 2 or len(diffs) - 1 not in T_QUANTILE_95:
        return None
    mean = statistics.fmean(diffs)
    half = T_QUANTILE_95[len(diffs) - 1] * statistics.stdev(diffs) / math.sqrt(len(diffs))
    return mean - half, mean + half


# --- training ----------------------------------------------------------------------------------

def late_trend(epochs: list[tuple[int, float]]) -> float | None:
    """How much L_disp changes over the last CONVERGENCE_EPOCHS epochs (%): the least-squares
    line through their per-epoch means, its change from the first to the last of them, against
    their mean. A fit, as one epoch's mean is noisy (random crops); the last epochs only, so
    that the drop an lr step causes before them does not count as 'still improving'. None for
    fewer than 3 epochs."""
    losses = [loss for _, loss in epochs][-CONVERGENCE_EPOCHS:]
    if len(losses) < 3:
        return None
    slope, _ = statistics.linear_regression(range(len(losses)), losses)
    return 100.0 * slope * (len(losses) - 1) / statistics.fmean(losses)


def lr_drop_in_window(recipe: dict) -> bool:
    """Whether a training recipe (params.yaml's pretrain or finetune section) drops its lr
    between two of the last CONVERGENCE_EPOCHS epochs: then late_trend's window holds the drop.
    A milestone m drops the lr after epoch m."""
    first = recipe["epochs"] - CONVERGENCE_EPOCHS + 1
    return any(first <= m < recipe["epochs"] for m in recipe["milestones"])


# --- the expected directions ---------------------------------------------------------------------

@dataclass(frozen=True)
class Check:
    """One expected direction, what was measured, and whether it holds."""

    expectation: str
    measured: str
    holds: bool


def expectations(study: dict) -> list[Check]:
    """The issue's expected directions, each checked against the paired seed means: the depth
    loss's far-range gain and near-range cost, the fg/bg split's foreground D1, and the learned
    model against SGBM. Only those whose runs are done."""
    checks = []
    for variant in ("disp-depth", lambda_name(PAPER_LAMBDA)):
        checks += range_checks(study, variant)
    checks += foreground_checks(study)
    checks += sgbm_checks(study)
    return checks


def range_checks(study: dict, variant: str) -> list[Check]:
    """50-80 m depth EPE -15 % or better, 0-20 m within +5 %: paired relative changes."""
    far = paired(study, variant, MEASURES["depth EPE 50-80 m (m)"])
    near = paired(study, variant, MEASURES["depth EPE 0-20 m (m)"])
    if far is None:
        return []
    n = len(far.seeds)
    return [Check(f"{LABELS[variant]}: 50-80 m depth EPE -15 % or better",
                  f"{far.relative:+.1f} % ({n} seed(s))", far.relative <= -15),
            Check(f"{LABELS[variant]}: 0-20 m depth EPE within +5 %",
                  f"{near.relative:+.1f} % ({n} seed(s))", near.relative <= 5)]


def foreground_checks(study: dict) -> list[Check]:
    """The fg/bg split lowers foreground D1 against the unsplit depth loss and against L_disp:
    seed means over the seeds both have."""
    split = seeds_of(study, lambda_name(PAPER_LAMBDA))
    checks = []
    for other in ("disp-depth", BASELINE):
        runs = seeds_of(study, other)
        common = sorted(set(split) & set(runs))
        if common:
            new = statistics.fmean(split[s]["d1"]["fg"] for s in common)
            old = statistics.fmean(runs[s]["d1"]["fg"] for s in common)
            checks.append(Check(f"fg/bg split lowers foreground D1 against {LABELS[other]}",
                                f"{old:.2f} -> {new:.2f} % ({len(common)} seed(s))", new < old))
    return checks


def sgbm_checks(study: dict) -> list[Check]:
    """The learned model (L_disp + lambda fg/bg, seed mean) beats SGBM on D1 and EPE."""
    split = seeds_of(study, lambda_name(PAPER_LAMBDA))
    if not split or "sgbm" not in study:
        return []
    sgbm, mean = study["sgbm"]["metrics"], mean_metrics(split)
    return [Check(f"learned (L_disp + lambda fg/bg) beats SGBM on {key.upper()} all",
                  f"{mean[key]['all']:.2f} vs {sgbm[key]['all']:.2f} {unit}",
                  mean[key]["all"] < sgbm[key]["all"])
            for key, unit in (("d1", "%"), ("epe", "px"))]


# --- cost and machine ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Cost:
    """What the study's runs took, in minutes (None where no record says)."""

    pretrain: float | None     # the shared pretraining, once
    experiment: float | None   # an experiment (finetune + evaluate), median
    finetune: float | None     # its finetuning alone, median
    experiments: int           # experiments with a run record


def cost_of(study: dict) -> Cost:
    """The cost of a study from its runs' records: pretrain.json, run.json, finetune.json."""
    runs = runs_of(study)
    pretrain = study.get("pretrained", {}).get("pretrain.json", {}).get("seconds")
    finetunes = [e["finetune.json"]["seconds"] for e in study.values() if "finetune.json" in e]
    return Cost(pretrain=None if pretrain is None else pretrain / 60,
                experiment=median_minutes([r["seconds"] for r in runs]),
                finetune=median_minutes(finetunes), experiments=len(runs))


def median_minutes(seconds: list[float]) -> float | None:
    return statistics.median(seconds) / 60 if seconds else None


def machines_of(study: dict) -> tuple[list[str], int]:
    """The machines the runs recorded (machine_label's lines, each once, in run order) and how
    many runs recorded none (run.json had no machine before it was recorded)."""
    runs = runs_of(study)
    labels = list(dict.fromkeys(machine_label(r["machine"]) for r in runs if "machine" in r))
    return labels, sum("machine" not in r for r in runs)
