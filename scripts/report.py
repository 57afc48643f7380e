"""The one report command: every study's page and figures, and the default run's pictures.

    python scripts/report.py NAME [--recipe RECIPE] [--out PAGE.md]   # one study's page
    python scripts/report.py default-run                               # docs/figures/default_run_*.png
    python scripts/report.py all                                       # every page and picture
    python scripts/report.py --help                                    # the studies and commands

NAME is a study of study.registry (`--help` lists them, with the commands of their own, such as
the precision study's `compare` and the decisive study's `mask-stats`). A page reads
results/ablation/<recipe>/ as `python scripts/studies.py run` exports it; its numbers, intervals
and verdicts are study.statistics', its words its study's (study/<name>/page.py). A page may be
made at any point of its study: it says how many runs have finished.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from study.default_run import write_figures
from study.pages import relative
from study.recipes import RecipeError
from study.registry import studies

PROJECT = Path(__file__).resolve().parents[1]


def default_run(results: Path, left_images: Path, out: Path, sample: str | None = None,
                pretrained: bool = True) -> None:
    try:
        written = write_figures(results, left_images, out, sample, pretrained)
    except ValueError as error:
        raise SystemExit(f"report: {error}") from None
    for path in written:
        print(f"wrote {relative(PROJECT, path)}")


def parse() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    for name, study in studies().items():
        page = commands.add_parser(name, help=f"the {name} study's page (recipe {study.recipe})")
        page.add_argument("--recipe", default=study.recipe)
        page.add_argument("--out", type=Path, help="the page's path (default: its docs/ page)")
        page.set_defaults(handler=lambda args, study=study: study.page(PROJECT, args.recipe,
                                                                       args.out))
        if study.add_commands is not None:
            study.add_commands(commands, PROJECT)
    figures = commands.add_parser("default-run", help="the default run's pictures for README")
    figures.add_argument("--results", type=Path, default=PROJECT / "results/evaluate",
                         help="the evaluate stage's results (default: %(default)s)")
    figures.add_argument("--left-images", type=Path, default=PROJECT / "data/synth/kitti/image_2",
                         help="left images of the finetuning set (default: %(default)s)")
    figures.add_argument("--sample", help="image id to show, e.g. 000160_10 (default: the first "
                         "of results/evaluate/images)")
    figures.add_argument("--out", type=Path, default=PROJECT / "docs/figures",
                         help="folder for the PNGs (default: %(default)s)")
    figures.add_argument("--no-pretrained", action="store_true",
                         help="draw the depth bins of the finetuned model only")
    figures.set_defaults(handler=lambda args: default_run(
        args.results, args.left_images, args.out, args.sample, not args.no_pretrained))
    every = commands.add_parser("all", help="every study's page and the default run's pictures")
    every.set_defaults(handler=lambda args: everything())
    return parser.parse_args()


def everything() -> None:
    for study in studies().values():
        study.page(PROJECT, study.recipe, None)
    default_run(PROJECT / "results/evaluate", PROJECT / "data/synth/kitti/image_2",
                PROJECT / "docs/figures")


def main() -> int:
    args = parse()
    try:
        args.handler(args)
    except RecipeError as error:
        raise SystemExit(f"report: {error}") from None
    return 0


if __name__ == "__main__":
    sys.exit(main())
