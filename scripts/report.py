"""Write docs/RESULTS.md (and its lambda-curve plot) from the ablation study's metrics files.

    python scripts/report.py [--profile benchmark-long] [--compare benchmark] [--out docs/RESULTS.md]

Reads results/ablation/<profile>/ as scripts/ablation.py writes it: one folder per experiment
with evaluate.json (the metrics of `lrstereo evaluate` / the evaluate stage), run.json (the
params it ran with, its cost) and finetune_disp_per_epoch.tsv; pretrained/ for the shared pretrained
model; sgbm/ for the classical baseline. Every number in the report is computed here from those
files; the paper's numbers are the ones of its tables (PAPER below). Experiments not run yet
show as "-", so the report can be made from a study run in parts.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt
import yaml

from pipeline.datasets.splits import read_split

PROJECT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(PROJECT / "scripts"))
from ablation import (
    DEFAULT_PROFILE,
    LAMBDA_GRID,
    PAPER_LAMBDA,
    RESULTS,
    SWEEP,
    lambda_name,
    sweep_name,
)

BINS = ("0-10", "10-20", "20-30", "30-40", "40-50", "50-60", "60-70", "70-80")
BEYOND = "80-inf"
# pooled ranges of the expectations: near (0-20 m) and far (50-80 m)
NEAR, FAR = ("0-10", "10-20"), ("50-60", "60-70", "70-80")
VARIANTS = {"disp": "L_disp", "depth": "L_depth", "disp-depth": "L_disp + L_depth",
            lambda_name(PAPER_LAMBDA): f"L_disp + lambda fg/bg (lambda {PAPER_LAMBDA:g})"}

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


# --- reading the study -------------------------------------------------------------------------

def read_study(folder: Path) -> dict[str, dict]:
    """name -> {"metrics", "run", "loss"} of every finished experiment (and pretrained, sgbm)."""
    study = {}
    for path in sorted(folder.glob("*/evaluate.json")):
        entry = {"metrics": json.loads(path.read_text())}
        run_file = path.parent / "run.json"
        if run_file.is_file():
            entry["run"] = json.loads(run_file.read_text())
        for name in ("finetune_disp_per_epoch.tsv", "pretrain_disp_per_epoch.tsv"):
            if (path.parent / name).is_file():
                entry[name] = read_loss(path.parent / name, "disp")
        for name in ("pretrain.json", "finetune.json"):
            if (path.parent / name).is_file():
                entry[name] = json.loads((path.parent / name).read_text())
        study[path.parent.name] = entry
    return study


def read_loss(path: Path, column: str) -> list[tuple[int, float]]:
    """(step, value) rows of a DVCLive .tsv log."""
    with path.open() as handle:
        return [(int(row["step"]), float(row[column]))
                for row in csv.DictReader(handle, delimiter="\t")]


def runs_of(study: dict) -> list[dict]:
    """The run.json records of a study's experiments (pretrained/ and sgbm/ have none)."""
    return [entry["run"] for entry in study.values() if "run" in entry]


def seeds_of(study: dict, variant: str) -> dict[int, dict]:
    """seed -> metrics of `variant`'s runs named <variant>-seed<N>."""
    prefix = f"{variant}-seed"
    return {int(name[len(prefix):]): entry["metrics"] for name, entry in study.items()
            if name.startswith(prefix) and name[len(prefix):].isdigit()}


def pooled(metrics: dict, key: str, bins) -> float | None:
    """A per-bin mean of all pixels (`key`: depth_epe, depth_bias, ...) pooled over several
    bins, weighted by their pixel counts."""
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
    "depth EPE 20-50 m (m)": lambda m: pooled(m, "depth_epe", ("20-30", "30-40", "40-50")),
    "depth EPE 50-80 m (m)": lambda m: pooled(m, "depth_epe", FAR),
    "depth bias 50-80 m (m)": lambda m: pooled(m, "depth_bias", FAR),
    "depth EPE > 80 m (m)": lambda m: m["depth_epe"][BEYOND],
    "depth bias > 80 m (m)": lambda m: m["depth_bias"][BEYOND],
}


def mean_metrics(runs: dict[int, dict]) -> dict | None:
    """The seed-mean of every per-bin and all/fg/bg value of `runs` (None when no run)."""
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


# --- formatting --------------------------------------------------------------------------------

def fmt(value, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def relative(new: float | None, old: float | None) -> float | None:
    return None if new is None or old is None or old == 0 else 100.0 * (new - old) / old


# --- sections ------------------------------------------------------------------------------------

def section_setup(profile: str, study: dict) -> str:
    overrides = yaml.safe_load((PROJECT / "profiles" / f"{profile}.yaml").read_text())
    runs = runs_of(study)
    params = runs[0]["params"] if runs else yaml.safe_load((PROJECT / "params.yaml").read_text())
    model, synth = params["model"], params["synth"]
    pretrained = study.get("pretrained", {})
    seconds = [r["seconds"] for r in runs]
    pretrain_seconds = pretrained.get("pretrain.json", {}).get("seconds")
    finetune_seconds = [e["finetune.json"]["seconds"] for e in study.values() if "finetune.json" in e]
    val_images = pretrained.get("metrics", {}).get("images", "-")
    train_pairs = len(read_split(PROJECT / params["data"]["finetune"]["train_split"]))
    lines = [
        "## Setup",
        "",
        f"Profile `{profile}` (`profiles/{profile}.yaml`) over `params.yaml`:",
        "",
        "```yaml",
        yaml.safe_dump(overrides, sort_keys=False).strip(),
        "```",
        "",
        (f"Data: the embedded synthetic benchmark, {synth['height']} x {synth['width']} px, "
        f"f = {synth['focal']:g} px, B = {synth['baseline']:g} m (f * B as KITTI's); pretraining on "
        f"{synth['pretrain']['images']} pairs, finetuning on the {train_pairs}-pair train split, every number "
        f"below on the {val_images} validation images (dense ground truth, all pixels). Model: "
        f"PSMNet of width {model['width']}, {model['num_hourglasses']} hourglass(es), maxdisp "
        f"{model['maxdisp']}. Every experiment finetunes the one shared L_disp-pretrained model "
        "with its own loss, so the paper's loss acts in finetuning only (the paper pretrains "
        "with it too); a seed changes finetuning's crops and order, and the variants of one seed "
        "share them (paired runs)."),
        "",
        ("Commands: `python scripts/ablation.py --profile "
         f"{profile}` runs every part (or `--parts ...` one part at a time; finished experiments "
         "are skipped, so it may run in parts), then this report's command above. How this "
         "study was actually run: the discussion at the end."),
        "",
        ("Cost on the 2-core CPU (AMD EPYC, no GPU): the shared pretraining "
        f"{fmt(pretrain_seconds and pretrain_seconds / 60, 1)} min once; an experiment (finetune "
        f"+ evaluate) median {fmt(seconds and statistics.median(seconds) / 60, 1)} min "
        f"(finetuning alone {fmt(finetune_seconds and statistics.median(finetune_seconds) / 60, 1)}"
        f" min); {len(runs)} experiments done."),
    ]
    return "\n".join(lines)


# epochs of the convergence check: is L_disp still falling over the last ones?
CONVERGENCE_EPOCHS = 5


def late_trend(epochs: list[tuple[int, float]]) -> float | None:
    """How much L_disp changes over the last CONVERGENCE_EPOCHS epochs (%): the least-squares
    line through their per-epoch means, its change from the first to the last of them, against
    their mean. A fit, as one epoch's mean is noisy (random crops); the last epochs only, so
    that the drop an lr step causes before them does not count as 'still improving'."""
    losses = [loss for _, loss in epochs][-CONVERGENCE_EPOCHS:]
    if len(losses) < 3:
        return None
    slope, _ = statistics.linear_regression(range(len(losses)), losses)
    return 100.0 * slope * (len(losses) - 1) / statistics.fmean(losses)


def pretraining_of(run_params: dict) -> str:
    recipe = run_params["pretrain"]
    drops = ", ".join(map(str, recipe["milestones"])) or "none"
    return f"{recipe['epochs']} epochs, lr {recipe['lr']:g}, lr drops after epoch(s) {drops}"


def section_convergence(study: dict) -> str:
    pretrained = study.get("pretrained")
    if not pretrained or "pretrain_disp_per_epoch.tsv" not in pretrained:
        return "## Convergence\n\nNo pretraining log yet."

    def row(label, epochs):
        shown = ", ".join(f"{loss:.2f}" for _, loss in epochs)
        return [label, str(len(epochs)), shown, f"{fmt(late_trend(epochs), 1)} %"]

    rows = [row("pretraining", pretrained["pretrain_disp_per_epoch.tsv"])]
    rows += [row(f"finetuning {name}", entry["finetune_disp_per_epoch.tsv"])
             for name, entry in study.items()
             if name.startswith("disp-seed") and "finetune_disp_per_epoch.tsv" in entry]
    runs = runs_of(study)
    recipe = f" Pretraining: {pretraining_of(runs[0]['params'])}." if runs else ""
    lines = ["## Convergence of the L_disp baseline", "",
             ("Training L_disp (px, smooth-L1 summed over PSMNet's weighted outputs), mean over "
              "each epoch; the last column is the trend over the last "
              f"{CONVERGENCE_EPOCHS} epochs: the change along a least-squares line through them, "
              "against their mean (near 0: no longer improving; for finetuning's 10 epochs the "
              "window holds its lr drop). Finetuning's loss is on other data (the 160 KITTI-like "
              f"pairs).{recipe}"),
             "", table(["run", "epochs", "L_disp per epoch",
                        f"trend over the last {CONVERGENCE_EPOCHS} epochs"], rows)]
    base = mean_metrics(seeds_of(study, "disp"))
    if base:
        lines += ["", "The pretrained model against L_disp finetuned from it (seed mean):", "",
                  table(["model", "D1 all %", "EPE px", "depth EPE 50-80 m", "depth bias 50-80 m",
                         "depth EPE > 80 m"],
                        [[name, fmt(m["d1"]["all"]), fmt(m["epe"]["all"]),
                          fmt(pooled(m, "depth_epe", FAR)), fmt(pooled(m, "depth_bias", FAR)),
                          fmt(m["depth_epe"][BEYOND])]
                         for name, m in (("pretrained (L_disp)", pretrained["metrics"]),
                                         ("finetuned L_disp", base))])]
    return "\n".join(lines)


# the measures the profile comparison shows: L_disp's level, then what the depth loss changes
COMPARED = ("D1 all (%)", "D1 fg (%)", "EPE all (px)", "depth EPE 0-20 m (m)",
            "depth EPE 50-80 m (m)", "depth bias 50-80 m (m)", "depth EPE > 80 m (m)")


def section_profiles(studies: dict[str, dict]) -> str:
    """The same runs under each profile: what a longer pretraining changes in the L_disp
    baseline and in the depth-loss variants' paired differences."""
    def mean_sd(runs, measure):
        values = [measure(m) for m in runs.values()]
        if not values or None in values:
            return "-"
        spread = f" +- {statistics.stdev(values):.2f}" if len(values) > 1 else ""
        return f"{statistics.fmean(values):.2f}{spread}"

    setup_rows, level_rows, change_rows = [], [], []
    for profile, study in studies.items():
        runs = runs_of(study)
        pretrained = study.get("pretrained", {})
        epochs = pretrained.get("pretrain_disp_per_epoch.tsv")
        m = pretrained.get("metrics")
        setup_rows.append([profile, pretraining_of(runs[0]["params"]) if runs else "-",
                           f"{fmt(late_trend(epochs) if epochs else None, 1)} %",
                           fmt(m and m["d1"]["all"]), fmt(m and pooled(m, "depth_epe", FAR))])
        base = seeds_of(study, "disp")
        level_rows.append([f"{profile} ({len(base)} seed(s))",
                           *[mean_sd(base, MEASURES[label]) for label in COMPARED]])
    for variant in ("disp-depth", lambda_name(PAPER_LAMBDA)):
        for profile, study in studies.items():
            cells = []
            for label in COMPARED:
                p = paired(study, variant, MEASURES[label])
                if p is None:
                    cells.append("-")
                elif "bias" in label or "%" in label or p["relative"] is None:
                    cells.append(f"{p['mean']:+.2f}")  # points of D1, metres of bias
                else:
                    cells.append(f"{p['relative']:+.1f} %")
            change_rows.append([f"{VARIANTS[variant]}, {profile}", *cells])
    return "\n".join([
        "## Pretraining length: the profiles compared", "",
        ("The same experiments under each profile (the profiles differ in pretraining only). If "
         "a longer pretraining leaves the L_disp baseline and the depth loss's effect where they "
         "were, the study's findings do not hang on training length."), "",
        table(["profile", "pretraining",
               f"pretraining L_disp, trend over the last {CONVERGENCE_EPOCHS} epochs",
               "pretrained D1 all %", "pretrained depth EPE 50-80 m"], setup_rows), "",
        "L_disp finetuned, mean +- sd over seeds:", "",
        table(["profile", *COMPARED], level_rows), "",
        ("Paired change against L_disp of the same profile and seed (seed mean): relative for "
         "errors in px and m, a difference for D1 (points) and bias (m)."), "",
        table(["variant, profile", *COMPARED], change_rows)])


def section_table3(study: dict) -> str:
    rows = []
    for variant, label in VARIANTS.items():
        runs = seeds_of(study, variant)
        mean = mean_metrics(runs)
        cells = [fmt(mean["depth_epe"][b]) if mean else "-" for b in (*BINS, BEYOND)]
        rows.append([f"{label} (ours, {len(runs)} seed(s))", *cells])
    if "sgbm" in study:
        rows.append(["OpenCV StereoSGBM (ours)",
                     *[fmt(study["sgbm"]["metrics"]["depth_epe"][b]) for b in (*BINS, BEYOND)]])
    for label, values in PAPER["table3_depth_epe"].items():
        rows.append([f"{label} (paper)", *[fmt(v) for v in values], "-"])
    return "\n".join(["## Table 3: depth EPE (m) per bin of true depth", "",
                      table(["loss", *[f"{b} m" for b in BINS], "> 80 m"], rows)])


def section_table4(study: dict) -> str:
    rows = []
    for variant, label in VARIANTS.items():
        runs = seeds_of(study, variant)
        mean = mean_metrics(runs)
        rows.append([f"{label} (ours, {len(runs)} seed(s))",
                     *[fmt(mean["d1"][k]) if mean else "-" for k in ("fg", "bg", "all")]])
    if "sgbm" in study:
        rows.append(["OpenCV StereoSGBM (ours)",
                     *[fmt(study["sgbm"]["metrics"]["d1"][k]) for k in ("fg", "bg", "all")]])
    for label, values in PAPER["table4_d1_fg_bg_all"].items():
        rows.append([f"{label} (paper)", *[fmt(v) for v in values]])
    return "\n".join(["## Table 4: D1 (%) by loss", "",
                      table(["loss", "D1 fg", "D1 bg", "D1 all"], rows)])


def section_table5(study: dict) -> str:
    ours = {"L_disp": "disp-seed0", "L_disp + L_fg (lambda 1)": f"{lambda_name(1.0)}-seed0",
            "L_disp + L_bg (lambda 0)": f"{lambda_name(0.0)}-seed0",
            "L_disp + L_fg + L_bg (lambda 0.6)": f"{lambda_name(PAPER_LAMBDA)}-seed0"}
    rows = []
    for label, name in ours.items():
        m = study.get(name, {}).get("metrics")
        rows.append([f"{label} (ours, seed 0)",
                     *([fmt(m["d1"][k]) for k in ("all", "fg", "bg")]
                       + [fmt(m["epe"][k]) for k in ("all", "fg", "bg")] if m else ["-"] * 6)])
    for label, values in PAPER["table5"].items():
        rows.append([f"{label} (paper)", *[fmt(v) for v in values]])
    return "\n".join(["## Table 5: the fg and bg depth terms", "",
                      table(["loss", "D1 all", "D1 fg", "D1 bg", "EPE all", "EPE fg", "EPE bg"],
                            rows)])


def paired(study: dict, variant: str, measure) -> dict | None:
    """`variant` minus L_disp, seed by seed (runs of one seed share the pretrained model and the
    finetuning crops): the per-seed differences, their mean and spread, L_disp's mean and the
    relative change of the mean. None when no seed has both runs."""
    base, runs = seeds_of(study, "disp"), seeds_of(study, variant)
    common = [s for s in sorted(set(runs) & set(base))
              if measure(runs[s]) is not None and measure(base[s]) is not None]
    if not common:
        return None
    diffs = [measure(runs[s]) - measure(base[s]) for s in common]
    base_mean = statistics.fmean(measure(base[s]) for s in common)
    mean = statistics.fmean(diffs)
    return {"seeds": common, "diffs": diffs, "base": base_mean, "mean": mean,
            "sd": statistics.stdev(diffs) if len(diffs) > 1 else None,
            "relative": relative(base_mean + mean, base_mean)}


def section_paired(study: dict) -> str:
    lines = ["## Paired differences against L_disp", "",
             ("Each seed's run minus the L_disp run of the same seed (same pretrained model, same "
             "finetuning crops); mean +- sample standard deviation over seeds, then each seed's "
             "difference. Negative is better for errors; for a bias, nearer to 0 is better.")]
    for variant in ("disp-depth", lambda_name(PAPER_LAMBDA), "depth"):
        rows, seeds = [], None
        for label, measure in MEASURES.items():
            p = paired(study, variant, measure)
            if p is None:
                continue
            seeds = seeds or p["seeds"]
            spread = "" if p["sd"] is None else f" +- {p['sd']:.2f}"
            # a relative change of a signed bias means nothing
            change = "-" if "bias" in label or p["relative"] is None else f"{p['relative']:+.1f} %"
            rows.append([label, fmt(p["base"]), f"{fmt(p['mean'])}{spread}", change,
                         ", ".join(f"{d:+.2f}" for d in p["diffs"])])
        if rows:
            lines += ["", (f"### {VARIANTS[variant]} - L_disp ({len(seeds)} seed(s): "
                          f"{', '.join(map(str, seeds))})"), "",
                      table(["measure", "L_disp (mean)", "difference", "relative", "per seed"],
                            rows)]
    return "\n".join(lines)


def section_whole_picture(study: dict) -> str:
    rows = []
    entries = [(VARIANTS[v], mean_metrics(seeds_of(study, v))) for v in VARIANTS]
    if "sgbm" in study:
        entries.append(("OpenCV StereoSGBM", study["sgbm"]["metrics"]))
    if "pretrained" in study:
        entries.append(("pretrained (L_disp)", study["pretrained"]["metrics"]))
    for label, m in entries:
        if m is None:
            continue
        for key, name in (("depth_epe", "mean abs. error"), ("depth_median", "median abs. error"),
                          ("depth_bias", "bias (pred - true)")):
            rows.append([label, name, *[fmt(m[key][b]) for b in (*BINS, BEYOND)]])
    counts = next((m for _, m in entries if m), None)
    pixel_row = ([["pixels", "(count)", *[str(round(counts["depth_pixels"][b])) for b in (*BINS, BEYOND)]]]
                 if counts else [])
    return "\n".join(["## The whole picture: depth error per bin (m), mean, median and bias", "",
                      ("Seed means for the loss variants. Bias is the mean signed error: negative "
                      "means too near (disparity overestimated)."), "",
                      table(["model", "statistic", *[f"{b} m" for b in BINS], "> 80 m"],
                            rows + pixel_row)])


def section_lambda(study: dict, figure: Path, out: Path) -> str:
    points = [(lam, study[f"{lambda_name(lam)}-seed0"]["metrics"]) for lam in LAMBDA_GRID
              if f"{lambda_name(lam)}-seed0" in study]
    if not points:
        return "## The lambda curve\n\nNo lambda run yet."
    base = study.get("disp-seed0", {}).get("metrics")
    figure.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    for axis, group in zip(axes, ("all", "fg", "bg")):
        axis.plot([p[0] for p in points], [p[1]["d1"][group] for p in points], "o-",
                  label="L_disp + lambda fg/bg")
        if base:
            axis.axhline(base["d1"][group], color="red", linestyle=":", label="L_disp")
        axis.set_xlabel("lambda")
        axis.set_ylabel(f"D1 {group} (%)")
        axis.set_title(f"D1 {group}")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(figure, dpi=100)
    plt.close(fig)
    rows = [[f"{lam:g}", *[fmt(m["d1"][g]) for g in ("all", "fg", "bg")],
             fmt(pooled(m, "depth_epe", NEAR)), fmt(pooled(m, "depth_epe", FAR)),
             fmt(m["depth_epe"][BEYOND])] for lam, m in points]
    if base:
        rows.append(["L_disp", *[fmt(base["d1"][g]) for g in ("all", "fg", "bg")],
                     fmt(pooled(base, "depth_epe", NEAR)), fmt(pooled(base, "depth_epe", FAR)),
                     fmt(base["depth_epe"][BEYOND])])
    return "\n".join(["## The lambda curve (seed 0)", "",
                      f"![D1 against lambda]({figure.relative_to(out.parent).as_posix()})", "",
                      ("The paper's curves (its Fig. 4) are V-shaped with the minimum near "
                      "lambda = 0.6, below the L_disp line."), "",
                      table(["lambda", "D1 all", "D1 fg", "D1 bg", "depth EPE 0-20 m",
                             "depth EPE 50-80 m", "depth EPE > 80 m"], rows)])


def section_sweep(study: dict) -> str:
    rows = []
    settings = [(f"{lambda_name(PAPER_LAMBDA)}-seed0", "beta 1, depth 1-80 m (default)")]
    settings += [(sweep_name(change, 0), " ".join(f"{k} = {v:g}" for k, v in change.items()))
                 for change in SWEEP]
    for name, label in settings:
        m = study.get(name, {}).get("metrics")
        rows.append([label, *([fmt(m["d1"]["all"]), fmt(pooled(m, "depth_epe", NEAR)),
                               fmt(pooled(m, "depth_epe", FAR)), fmt(pooled(m, "depth_bias", FAR)),
                               fmt(m["depth_epe"][BEYOND]), fmt(m["depth_bias"][BEYOND])]
                              if m else ["-"] * 6)])
    return "\n".join([("## Sweep of the depth loss's range and weight (L_disp + lambda fg/bg, "
                      "lambda 0.6, seed 0)"), "",
                      table(["setting", "D1 all", "EPE 0-20 m", "EPE 50-80 m", "bias 50-80 m",
                             "EPE > 80 m", "bias > 80 m"], rows)])


def section_expectations(study: dict) -> str:
    """The issue's expected directions, each checked against the paired seed means."""
    base = seeds_of(study, "disp")
    checks = []
    for variant in ("disp-depth", lambda_name(PAPER_LAMBDA)):
        far = paired(study, variant, MEASURES["depth EPE 50-80 m (m)"])
        near = paired(study, variant, MEASURES["depth EPE 0-20 m (m)"])
        if far is not None:
            n = len(far["seeds"])
            checks.append([f"{VARIANTS[variant]}: 50-80 m depth EPE -15 % or better",
                           f"{far['relative']:+.1f} % ({n} seed(s))",
                           "yes" if far["relative"] <= -15 else "no"])
            checks.append([f"{VARIANTS[variant]}: 0-20 m depth EPE within +5 %",
                           f"{near['relative']:+.1f} % ({n} seed(s))",
                           "yes" if near["relative"] <= 5 else "no"])
    fgbg, plain = seeds_of(study, lambda_name(PAPER_LAMBDA)), seeds_of(study, "disp-depth")
    for other, label in ((plain, "L_disp + L_depth"), (base, "L_disp")):
        common = sorted(set(fgbg) & set(other))
        if common:
            new = statistics.fmean(fgbg[s]["d1"]["fg"] for s in common)
            old = statistics.fmean(other[s]["d1"]["fg"] for s in common)
            checks.append([f"fg/bg split lowers foreground D1 against {label}",
                           f"{old:.2f} -> {new:.2f} % ({len(common)} seed(s))",
                           "yes" if new < old else "no"])
    if fgbg and "sgbm" in study:
        sgbm = study["sgbm"]["metrics"]
        mean = mean_metrics(fgbg)
        for key, unit in (("d1", "%"), ("epe", "px")):
            checks.append([f"learned (L_disp + lambda fg/bg) beats SGBM on {key.upper()} all",
                           f"{mean[key]['all']:.2f} vs {sgbm[key]['all']:.2f} {unit}",
                           "yes" if mean[key]["all"] < sgbm[key]["all"] else "no"])
    if not checks:
        return "## Expected directions\n\nNot enough runs yet."
    return "\n".join(["## Expected directions (from the issue), checked", "",
                      table(["expectation", "measured", "holds"], checks)])


def report(profile: str, out: Path, folder: Path | None = None,
           compare: dict[str, Path] | None = None) -> str:
    """The report's Markdown; writes the lambda-curve figure next to `out` (figures/).
    `folder`: the study's metrics (default results/ablation/<profile>); `compare`: other
    profiles' metrics folders, shown next to this one's in a section of their own."""
    folder = folder or RESULTS / profile
    study = read_study(folder)
    if not study:
        raise SystemExit(f"report: no experiment in {folder}; run scripts/ablation.py first")
    others = {}
    for name, other in (compare or {}).items():
        others[name] = read_study(other)
        if not others[name]:
            raise SystemExit(f"report: no experiment in {other} (--compare {name}); run "
                             f"scripts/ablation.py --profile {name} first, or leave it out")
    figure = out.parent / "figures" / f"{profile}_lambda_curve.png"
    discussion = PROJECT / "docs" / f"{profile}_discussion.md"
    command = " ".join(["python scripts/report.py --profile", profile,
                        *(["--compare", *others] if others else []),
                        *([] if out == PROJECT / "docs" / "RESULTS.md"
                          else ["--out", out.relative_to(PROJECT).as_posix()
                                if out.is_relative_to(PROJECT) else str(out)])])
    parts = [
        (f"# Results: the {profile} profile\n\n"
        f"Generated by `{command}` from the metrics files in "
        f"`results/ablation/{profile}/` (do not edit by hand). Paper numbers: KITTI 2015 "
        "validation, the paper's Tables 3-5. Ours: the embedded synthetic benchmark, so compare "
        "directions and relative changes, not absolute values."),
        section_setup(profile, study),
        section_expectations(study),
        section_table3(study),
        section_table4(study),
        section_table5(study),
        section_paired(study),
        section_whole_picture(study),
        section_lambda(study, figure, out),
        section_sweep(study),
        section_convergence(study),
    ]
    if others:
        parts.append(section_profiles({profile: study, **others}))
    if discussion.is_file():
        parts.append(discussion.read_text().strip())
    return "\n\n".join(parts) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default=DEFAULT_PROFILE)
    parser.add_argument("--compare", nargs="*", default=[], metavar="PROFILE",
                        help="other profiles whose studies to set beside this one")
    parser.add_argument("--out", type=Path, default=PROJECT / "docs" / "RESULTS.md")
    args = parser.parse_args()
    out = args.out.resolve()
    text = report(args.profile, out, compare={name: RESULTS / name for name in args.compare})
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
