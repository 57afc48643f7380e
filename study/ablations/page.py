"""docs/RESULTS-<recipe>.md: the paper's ablations (Tables 3-5, the lambda curve) on a recipe
whose variants share one pretraining and differ in finetuning only.

Every comparison is a study.statistics.Difference of paired runs (the variants of one seed
share the pretrained model and the finetuning crops), its interval over the finetuning seeds
(the only replication here: one pretraining carries every seed), and every verdict is the one
rule's. Experiments not run yet show as "-", so the report can be made from a study run in
parts. Nothing here reads or draws a file (figures.py draws the lambda curve).
"""

from __future__ import annotations

import statistics as stats
from dataclasses import dataclass

import yaml

from study.ablations.plan import BASELINE, LABELS, SWEEP, sweep_name
from study.expectations import Expectation
from study.layout import LAMBDA_GRID, PAPER_LAMBDA, lambda_name, run_name, seed_of
from study.measures import ALL_BINS, BEYOND, BINS, FAR, MEASURES, NEAR, pooled
from study.runs import (
    by_seed,
    machines_of,
    mean_metrics,
    metrics_of,
    paired_records,
    records_of,
    seed_names,
)
from study.statistics import UNIT_RUN, Difference, expect_lower, expect_within, paired_difference
from study.tables import fmt, interval_words, table

# The paper's KITTI 2015 validation numbers (40 images), Tables 3, 4 and 5.
PAPER = {
    "table3_depth_epe": {
        "L_disp": (0.12, 0.38, 0.89, 1.50, 2.42, 3.69, 5.39, 6.47),
        "L_depth": (0.12, 0.35, 0.87, 1.51, 2.48, 3.68, 5.12, 5.89),
        "L_disp + L_depth": (0.13, 0.40, 0.86, 1.46, 2.33, 3.53, 4.61, 5.66),
    },
    "table4_d1_fg_bg_all": {
        "L_disp": (1.89, 1.83, 1.98),
        "L_depth": (1.66, 1.85, 1.90),
        "L_disp + L_depth": (1.53, 1.95, 1.95),
        "L_disp + lambda fg/bg (lambda 0.6)": (1.31, 1.80, 1.78),
    },
    # D1 all/fg/bg, EPE all/fg/bg
    "table5": {
        "L_disp": (1.98, 1.89, 1.83, 0.65, 1.18, 0.53),
        "L_disp + L_fg (lambda 1)": (2.03, 1.69, 1.99, 0.68, 1.16, 0.58),
        "L_disp + L_bg (lambda 0)": (2.06, 2.04, 1.87, 0.65, 1.18, 0.53),
        "L_disp + L_fg + L_bg (lambda 0.6)": (1.78, 1.31, 1.80, 0.63, 1.11, 0.53),
    },
}
# our runs of Table 5's rows (seed 0)
TABLE5_RUNS = {"L_disp": BASELINE, "L_disp + L_fg (lambda 1)": lambda_name(1.0),
               "L_disp + L_bg (lambda 0)": lambda_name(0.0),
               "L_disp + L_fg + L_bg (lambda 0.6)": lambda_name(PAPER_LAMBDA)}
# the measures of the paired-difference tables
PAIRED = ("D1 all", "D1 fg", "D1 bg", "EPE all", "depth EPE 0-20 m", "depth EPE 20-50 m",
          "depth EPE 50-80 m", "depth bias 50-80 m", "depth EPE > 80 m", "depth bias > 80 m")
BIN_HEADERS = (*[f"{b} m" for b in BINS], "> 80 m")
# the expected sizes: the depth loss's far gain, its near-range allowance
FAR_GAIN_PERCENT, NEAR_ALLOWANCE_PERCENT = 15.0, 5.0
# epochs of the convergence check: is L_disp still falling over the last ones?
CONVERGENCE_EPOCHS = 5


@dataclass(frozen=True)
class Context:
    """What the report shows beside the study's records, read by the command line."""

    recipe: str
    overrides: dict            # recipes/<recipe>.yaml as written
    params: dict               # the runs' params (params.yaml's while no run has a record)
    train_pairs: int           # pairs of the finetuning train split the params name
    command: str               # the command line that makes this report
    figure: str                # the lambda curve's path relative to the report
    discussion: str | None     # the hand-written discussion's path relative to the report
    superseded: str | None     # a line on a superseded study of the same question


def paired(study: dict, variant: str, label: str, baseline: str = BASELINE) -> Difference | None:
    """`variant` minus `baseline` (L_disp) seed by seed on MEASURES[label]."""
    runs, base, _ = paired_records(study, seed_names(study, variant),
                                   seed_names(study, baseline))
    return paired_difference(runs, base, MEASURES[label].of, UNIT_RUN)


def expectations(study: dict) -> list[Expectation]:
    """The issue's expected directions, checked on the finished runs."""
    split = lambda_name(PAPER_LAMBDA)
    checks = []
    for variant in ("disp-depth", split):
        far = paired(study, variant, "depth EPE 50-80 m")
        near = paired(study, variant, "depth EPE 0-20 m")
        if far is not None:
            checks += [Expectation(f"{LABELS[variant]}: 50-80 m depth EPE -{FAR_GAIN_PERCENT:g} % "
                                   "or better", far, expect_lower(far, FAR_GAIN_PERCENT)),
                       Expectation(f"{LABELS[variant]}: 0-20 m depth EPE within "
                                   f"+{NEAR_ALLOWANCE_PERCENT:g} %", near,
                                   expect_within(near, NEAR_ALLOWANCE_PERCENT))]
    for other in ("disp-depth", BASELINE):
        d = paired(study, split, "D1 fg", baseline=other)
        if d is not None:
            checks.append(Expectation(f"fg/bg split lowers foreground D1 against {LABELS[other]}",
                                      d, expect_lower(d), relative=False, unit="points"))
    split_runs = by_seed(study, split)
    if split_runs and "sgbm" in study:
        # SGBM is deterministic: its one result stands against each seed's run
        sgbm = dict.fromkeys(split_runs, study["sgbm"]["metrics"])
        for label in ("D1 all", "EPE all"):
            d = paired_difference(split_runs, sgbm, MEASURES[label].of, UNIT_RUN)
            checks.append(Expectation(f"learned (L_disp + lambda fg/bg) beats SGBM on {label}", d,
                                      expect_lower(d), relative=False,
                                      unit=MEASURES[label].difference_unit))
    return checks


def late_trend(epochs: list[tuple[int, float]]) -> float | None:
    """The change (%) of L_disp over the last CONVERGENCE_EPOCHS epochs along their
    least-squares line, against their mean; None for fewer than 3 epochs."""
    losses = [loss for _, loss in epochs][-CONVERGENCE_EPOCHS:]
    if len(losses) < 3:
        return None
    slope, _ = stats.linear_regression(range(len(losses)), losses)
    return 100.0 * slope * (len(losses) - 1) / stats.fmean(losses)


def lr_drop_in_window(recipe: dict) -> bool:
    """Whether a training recipe drops its lr between two of the last CONVERGENCE_EPOCHS epochs
    (a milestone m drops the lr after epoch m)."""
    first = recipe["epochs"] - CONVERGENCE_EPOCHS + 1
    return any(first <= m < recipe["epochs"] for m in recipe["milestones"])


def lambda_points(study: dict) -> list[tuple[float, dict]]:
    """(lambda, metrics) of the lambda curve's runs done so far (first seed), by lambda."""
    return [(lam, study[run_name(lambda_name(lam), 0)]["metrics"]) for lam in LAMBDA_GRID
            if run_name(lambda_name(lam), 0) in study]


# --- sections ----------------------------------------------------------------------------------

def section_title(context: Context) -> str:
    lines = [f"# Results: the paper's ablations ({context.recipe} recipe)", "",
             (f"Generated by `{context.command}` from the metrics files in "
              f"`results/ablation/{context.recipe}/` (do not edit by hand). Paper numbers: KITTI "
              "2015 validation, the paper's Tables 3-5. Ours: the embedded synthetic benchmark, "
              "so compare directions and relative changes, not absolute values.")]
    if context.superseded:
        lines += ["", context.superseded]
    return "\n".join(lines)


def section_setup(context: Context, study: dict) -> str:
    recipe, params = context.recipe, context.params
    model, synth = params["model"], params["synth"]
    val_images = study.get("pretrained", {}).get("metrics", {}).get("images", "-")
    labels, unrecorded = machines_of(study)
    if not labels:
        machine = ("a machine the run records do not name (the pairs take them as runs of one "
                   "machine and precision, which the records cannot confirm; "
                   "study.runs.comparable)")
    else:
        machine = "; ".join(labels) + (
            f" ({unrecorded} run(s) without a machine record)" if unrecorded else "")
    pretrain = study.get("pretrained", {}).get("pretrain.json", {}).get("seconds")
    experiments = [r["seconds"] for r in records_of(study)]
    finetunes = [e["finetune.json"]["seconds"] for e in study.values()
                 if "seconds" in e.get("finetune.json", {})]

    def median_minutes(seconds: list[float]) -> str:
        return fmt(stats.median(seconds) / 60 if seconds else None, 1)

    return "\n".join([
        "## Setup", "",
        f"Recipe `{recipe}` (`recipes/{recipe}.yaml`) over `params.yaml`:", "",
        "```yaml", yaml.safe_dump(context.overrides, sort_keys=False).strip(), "```", "",
        (f"Data: the embedded synthetic benchmark, {synth['height']} x {synth['width']} px, "
         f"f = {synth['focal']:g} px, B = {synth['baseline']:g} m (f * B as KITTI's); "
         f"pretraining on {synth['pretrain']['images']} pairs, finetuning on the "
         f"{context.train_pairs}-pair train split, every number below on the {val_images} "
         f"validation images (dense ground truth, all pixels). Model: PSMNet of width "
         f"{model['width']}, {model['num_hourglasses']} hourglass(es), maxdisp "
         f"{model['maxdisp']}. Every experiment finetunes the one shared L_disp-pretrained model "
         "with its own loss, so the paper's loss acts in finetuning only (the paper pretrains "
         "with it too); a seed changes finetuning's crops and order, and the variants of one "
         "seed share them (paired runs)."), "",
        ("Statistics (study.statistics): a difference is taken seed by seed; its 95 % interval "
         "is Student's t over the finetuning seeds, the unit of replication here (one "
         "pretraining carries them all, so the interval says nothing of what another "
         "pretraining would do). A direction counts as shown only when the interval excludes "
         "zero; otherwise *not shown*, whatever the mean says."), "",
        (f"Cost on {machine}: the shared pretraining {fmt(pretrain and pretrain / 60, 1)} min "
         f"once; an experiment (finetune + evaluate) median {median_minutes(experiments)} min "
         f"(finetuning alone {median_minutes(finetunes)} min); {len(experiments)} experiments "
         "done."),
    ])


def section_expectations(study: dict) -> str:
    checks = expectations(study)
    if not checks:
        return "## Expected directions\n\nNot enough runs yet."
    return "\n\n".join(["## Expected directions (from the issue), checked",
                        table(["expectation", "measured: difference [95 % interval]", "verdict"],
                              [[c.expectation, c.measured, c.verdict] for c in checks])])


def variant_rows(study: dict, cells) -> list[list[str]]:
    """One row per variant (its seed mean) and one for SGBM: `cells(metrics)` -> the cells;
    rows of variants not run yet are padded with "-" to the longest row."""
    rows = []
    for variant, label in LABELS.items():
        runs = by_seed(study, variant)
        mean = mean_metrics(runs)
        rows.append([f"{label} (ours, {len(runs)} seed(s))", *(cells(mean) if mean else [])])
    if "sgbm" in study:
        rows.append(["OpenCV StereoSGBM (ours)", *cells(study["sgbm"]["metrics"])])
    width = max(len(row) for row in rows)
    return [row + ["-"] * (width - len(row)) for row in rows]


def paper_rows(name: str, *padding: str) -> list[list[str]]:
    return [[f"{label} (paper)", *map(fmt, values), *padding]
            for label, values in PAPER[name].items()]


def section_paper_tables(study: dict) -> str:
    """Tables 3-5: ours (seed means; Table 5 seed 0) above the paper's numbers."""
    table5 = []
    for label, variant in TABLE5_RUNS.items():
        m = metrics_of(study, run_name(variant, 0))
        values = ([m[key][g] for key in ("d1", "epe") for g in ("all", "fg", "bg")] if m
                  else [None] * 6)
        table5.append([f"{label} (ours, seed 0)", *map(fmt, values)])
    tables = [
        ("## Table 3: depth EPE (m) per bin of true depth", ["loss", *BIN_HEADERS],
         variant_rows(study, lambda m: [fmt(m["depth_epe"][b]) for b in ALL_BINS])
         + paper_rows("table3_depth_epe", "-")),
        ("## Table 4: D1 (%) by loss", ["loss", "D1 fg", "D1 bg", "D1 all"],
         variant_rows(study, lambda m: [fmt(m["d1"][g]) for g in ("fg", "bg", "all")])
         + paper_rows("table4_d1_fg_bg_all")),
        ("## Table 5: the fg and bg depth terms (one seed)",
         ["loss", "D1 all", "D1 fg", "D1 bg", "EPE all", "EPE fg", "EPE bg"],
         table5 + paper_rows("table5")),
    ]
    return "\n\n".join(f"{title}\n\n{table(header, rows)}" for title, header, rows in tables)


def section_paired(study: dict) -> str:
    lines = ["## Paired differences against L_disp", "",
             ("Each seed's run minus the L_disp run of the same seed; the mean difference with "
              "its 95 % interval over seeds and its verdict, then each seed's difference. "
              "Negative is better for errors; for a bias, nearer to 0 is better (its relative "
              "change is not shown).")]
    for variant in ("disp-depth", lambda_name(PAPER_LAMBDA), "depth"):
        differences = {label: paired(study, variant, label) for label in PAIRED}
        differences = {label: d for label, d in differences.items() if d is not None}
        if not differences:
            continue
        seeds = next(iter(differences.values())).keys
        rows = [[label, fmt(d.base), interval_words(d, count=False),
                 "-" if MEASURES[label].signed or d.relative is None else f"{d.relative:+.1f} %",
                 d.verdict, ", ".join(f"{value:+.2f}" for value in d.diffs)]
                for label, d in differences.items()]
        lines += ["", (f"### {LABELS[variant]} - L_disp ({len(seeds)} seed(s): "
                       f"{', '.join(map(str, seeds))})"), "",
                  table(["measure", "L_disp (mean)", "difference [95 % interval]", "relative",
                         "verdict", "per seed"], rows)]
    return "\n".join(lines)


def section_whole_picture(study: dict) -> str:
    entries = [(LABELS[v], mean_metrics(by_seed(study, v))) for v in LABELS]
    if "sgbm" in study:
        entries.append(("OpenCV StereoSGBM", study["sgbm"]["metrics"]))
    if "pretrained" in study:
        entries.append(("pretrained (L_disp)", study["pretrained"]["metrics"]))
    entries = [(label, m) for label, m in entries if m is not None]
    rows = [[label, name, *[fmt(m[key][b]) for b in ALL_BINS]]
            for label, m in entries
            for key, name in (("depth_epe", "mean abs. error"),
                              ("depth_median", "median abs. error"),
                              ("depth_bias", "bias (pred - true)"))]
    if entries:
        counts = entries[0][1]["depth_pixels"]
        rows.append(["pixels", "(count)", *[str(round(counts[b])) for b in ALL_BINS]])
    return "\n\n".join([
        "## The whole picture: depth error per bin (m), mean, median and bias",
        ("Seed means for the loss variants. Bias is the mean signed error: negative means too "
         "near (disparity overestimated)."),
        table(["model", "statistic", *BIN_HEADERS], rows)])


def section_lambda(study: dict, figure: str) -> str:
    points = lambda_points(study)
    if not points:
        return "## The lambda curve\n\nNo lambda run yet."
    runs = [(f"{lam:g}", m) for lam, m in points]
    base = metrics_of(study, run_name(BASELINE, 0))
    if base:
        runs.append(("L_disp", base))
    rows = [[label, *[fmt(m["d1"][g]) for g in ("all", "fg", "bg")],
             fmt(pooled(m, "depth_epe", NEAR)), fmt(pooled(m, "depth_epe", FAR)),
             fmt(m["depth_epe"][BEYOND])] for label, m in runs]
    return "\n\n".join([
        "## The lambda curve (seed 0)", f"![D1 against lambda]({figure})",
        ("One seed per lambda: no interval, so no direction between two lambdas is shown here "
         "(docs/RESULTS.md tunes lambda with seeds). The paper's curves (its Fig. 4) are "
         "V-shaped with the minimum near lambda = 0.6."),
        table(["lambda", "D1 all", "D1 fg", "D1 bg", "depth EPE 0-20 m", "depth EPE 50-80 m",
               "depth EPE > 80 m"], rows)])


def section_sweep(study: dict) -> str:
    settings = {run_name(lambda_name(PAPER_LAMBDA), 0): "beta 1, depth 1-80 m (default)"}
    settings |= {sweep_name(change, 0): " ".join(f"{k} = {v:g}" for k, v in change.items())
                 for change in SWEEP}
    rows = []
    for name, label in settings.items():
        m = metrics_of(study, name)
        values = ([m["d1"]["all"], pooled(m, "depth_epe", NEAR), pooled(m, "depth_epe", FAR),
                   pooled(m, "depth_bias", FAR), m["depth_epe"][BEYOND], m["depth_bias"][BEYOND]]
                  if m else [None] * 6)
        rows.append([label, *map(fmt, values)])
    return "\n\n".join([
        ("## Sweep of the depth loss's range and weight (L_disp + lambda fg/bg, lambda 0.6, "
         "seed 0: one run each, no interval)"),
        table(["setting", "D1 all", "EPE 0-20 m", "EPE 50-80 m", "bias 50-80 m", "EPE > 80 m",
               "bias > 80 m"], rows)])


def section_convergence(study: dict, context: Context) -> str:
    pretrained = study.get("pretrained")
    if not pretrained or "pretrain_disp_per_epoch.tsv" not in pretrained:
        return "## Convergence\n\nNo pretraining log yet."
    logs = [("pretraining", pretrained["pretrain_disp_per_epoch.tsv"])]
    logs += [(f"finetuning {name}", entry["finetune_disp_per_epoch.tsv"])
             for name, entry in study.items()
             if seed_of(name, BASELINE) is not None and "finetune_disp_per_epoch.tsv" in entry]
    rows = [[label, str(len(epochs)), ", ".join(f"{loss:.2f}" for _, loss in epochs),
             f"{fmt(late_trend(epochs), 1)} %"] for label, epochs in logs]
    finetune = context.params["finetune"]
    drop = "holds its lr drop" if lr_drop_in_window(finetune) else "holds no lr drop"
    blocks = ["## Convergence of the L_disp baseline",
              ("Training L_disp (px, smooth-L1 summed over PSMNet's weighted outputs), mean over "
               "each epoch; the last column is the trend over the last "
               f"{CONVERGENCE_EPOCHS} epochs: the change along a least-squares line through them, "
               f"against their mean (near 0: no longer improving; for finetuning's "
               f"{finetune['epochs']} epochs the window {drop})."),
              table(["run", "epochs", "L_disp per epoch",
                     f"trend over the last {CONVERGENCE_EPOCHS} epochs"], rows)]
    base = mean_metrics(by_seed(study, BASELINE))
    if base:
        blocks += ["The pretrained model against L_disp finetuned from it (seed mean):",
                   table(["model", "D1 all %", "EPE px", "depth EPE 50-80 m",
                          "depth bias 50-80 m", "depth EPE > 80 m"],
                         [[name, fmt(m["d1"]["all"]), fmt(m["epe"]["all"]),
                           fmt(pooled(m, "depth_epe", FAR)), fmt(pooled(m, "depth_bias", FAR)),
                           fmt(m["depth_epe"][BEYOND])]
                          for name, m in (("pretrained (L_disp)", pretrained["metrics"]),
                                          ("finetuned L_disp", base))])]
    return "\n\n".join(blocks)


def section_discussion(context: Context) -> str:
    if not context.discussion:
        return ""
    return "\n\n".join(["## Discussion",
                        (f"What the study found, in words written by hand: [{context.discussion}]"
                         f"({context.discussion}). It was written for the same runs before the "
                         "one verdict rule; where it reads a seed mean as a direction, the "
                         "intervals and verdicts above decide.")])


def render(context: Context, study: dict) -> str:
    """The whole report."""
    parts = [section_title(context), section_setup(context, study), section_expectations(study),
             section_paper_tables(study), section_paired(study), section_whole_picture(study),
             section_lambda(study, context.figure), section_sweep(study),
             section_convergence(study, context), section_discussion(context)]
    return "\n\n".join(part for part in parts if part) + "\n"
