"""Write docs/RESULTS-<profile>.md (and its lambda-curve plot) from the paper's ablations' metrics.

    python scripts/report.py [--profile benchmark-long] [--compare benchmark] [--out docs/RESULTS-<profile>.md]

Reads results/ablation/<profile>/ as scripts/ablation.py writes it: one folder per experiment
with evaluate.json (the metrics of `lrstereo evaluate` / the evaluate stage), run.json (the
params it ran with, its cost, the machine) and finetune_disp_per_epoch.tsv; pretrained/ for the
shared pretrained model; sgbm/ for the classical baseline. The numbers are computed by
study.analysis and written up by study.report_text; this command reads the files around them
(the profile, the train split, the discussion), draws the lambda curve and writes the report.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt
import yaml

from pipeline.datasets.splits import read_split
from study.analysis import lambda_points, metrics_of, params_of, read_study
from study.experiments import BASELINE, DEFAULT_PROFILE, results_folder, run_name
from study.report_text import Context, render

PROJECT = Path(__file__).resolve().parents[1]
DOCS = PROJECT / "docs"


def report(profile: str, out: Path, folder: Path | None = None,
           compare: dict[str, Path] | None = None) -> str:
    """The report's Markdown; writes the lambda-curve figure next to `out` (figures/).
    `folder`: the study's metrics (default results/ablation/<profile>); `compare`: other
    profiles' metrics folders, shown next to this one's in a section of their own."""
    folder = folder or results_folder(PROJECT, profile)
    study = read_study(folder)
    if not study:
        raise SystemExit(f"report: no experiment in {folder}; run scripts/ablation.py first")
    others = {name: read_compared(name, other) for name, other in (compare or {}).items()}
    # the runs' own params; params.yaml's only while no run has its record
    params = params_of(study) or yaml.safe_load((PROJECT / "params.yaml").read_text())
    figure = out.parent / "figures" / f"{profile}_lambda_curve.png"
    if lambda_points(study):
        draw_lambda_curve(study, figure)
    discussion = PROJECT / "docs" / f"{profile}_discussion.md"
    context = Context(
        profile=profile,
        overrides=yaml.safe_load((PROJECT / "profiles" / f"{profile}.yaml").read_text()),
        params=params,
        train_pairs=len(read_split(PROJECT / params["data"]["finetune"]["train_split"])),
        command=command_line(profile, others, out),
        figure=figure.relative_to(out.parent).as_posix(),
        discussion=discussion.read_text() if discussion.is_file() else None)
    return render(context, study, others)


def read_compared(name: str, folder: Path) -> dict:
    """The study of a --compare profile; it must have runs."""
    study = read_study(folder)
    if not study:
        raise SystemExit(f"report: no experiment in {folder} (--compare {name}); run "
                         f"scripts/ablation.py --profile {name} first, or leave it out")
    return study


def default_out(profile: str) -> Path:
    return DOCS / f"RESULTS-{profile}.md"


def command_line(profile: str, others: dict, out: Path) -> str:
    """The command that makes this report, as its title says it."""
    where = [] if out == default_out(profile) else [
        "--out", out.relative_to(PROJECT).as_posix() if out.is_relative_to(PROJECT) else str(out)]
    return " ".join(["python scripts/report.py --profile", profile,
                     *(["--compare", *others] if others else []), *where])


def draw_lambda_curve(study: dict, figure: Path) -> None:
    """D1 all/fg/bg against lambda (first seed), with L_disp's level as a line."""
    points = lambda_points(study)
    base = metrics_of(study, run_name(BASELINE, 0))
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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default=DEFAULT_PROFILE)
    parser.add_argument("--compare", nargs="*", default=[], metavar="PROFILE",
                        help="other profiles whose studies to set beside this one")
    parser.add_argument("--out", type=Path, help="default docs/RESULTS-<profile>.md")
    args = parser.parse_args()
    out = (args.out or default_out(args.profile)).resolve()
    text = report(args.profile, out,
                  compare={name: results_folder(PROJECT, name) for name in args.compare})
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"wrote {out.relative_to(PROJECT) if out.is_relative_to(PROJECT) else out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
