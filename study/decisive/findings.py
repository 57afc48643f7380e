"""The decisive study's numbers: comparisons of variants with their intervals, the tuning
split's lambda curves, the expected directions, per-bin changes.

A variant's run is compared with another's of the same (pretraining seed, finetuning seed):
the same initial weights and crops. Every comparison carries two intervals (study.statistics):
the one its verdict rests on, over the pretraining seeds (each the mean of its finetunings: they
share it), and beside it the narrower one over the pairs taken as independent.
"""

from __future__ import annotations

from dataclasses import dataclass

from study.decisive.plan import best_lambda, lambda_variant
from study.decisive.runs import seed_pair_names, tuning_by_seed_pair, tuning_names
from study.expectations import Expectation
from study.layout import LAMBDA_GRID
from study.measures import ALL_BINS, BEYOND, MEASURES, depth_bin_measure
from study.runs import paired_records
from study.statistics import (
    SHOWN_HIGHER,
    UNIT_PRETRAINING,
    UNIT_RUN,
    Difference,
    expect_lower,
    expect_within,
    paired_difference,
    summarize,
)

BASELINE = "disp"
# the mask sources compared, as the variants' names spell them, and their labels
SOURCE_LABELS = {"fgbg": "detector masks", "fgbg-oracle": "oracle masks",
                 "fgbg-background-matched": "background-matched pixels",
                 "fgbg-background-matched-pooled": "background pixels matched over the set",
                 "fgbg-depth-matched-any": "depth-matched pixels of any kind"}
LABELS = {"disp": "L_disp", "disp-depth": "L_disp + L_depth",
          **{variant: f"L_disp + fg/bg ({words})" for variant, words in SOURCE_LABELS.items()}}
# the sides of the sources' comparisons: the mask sources, and the unsplit depth loss
SIDE_LABELS = {**SOURCE_LABELS, "disp-depth": LABELS["disp-depth"]}
# the expectations: the depth loss's long-range gain, its near-range band, D1 all's limit
LONG_RANGE_GAIN = 12.0
NEAR_RANGE_BAND = 5.0
D1_ALL_LIMIT = 2.0


def variant_at(variant: str, lam: float | None, chosen: float | None) -> str:
    """The run-name variant of an fg/bg variant at `lam`: the first round's own name at its
    chosen lambda, the lambda-tagged name (fgbg-oracle-l06) at any other; a variant without
    lambda (disp, disp-depth, or `lam` None) is its own name."""
    if lam is None or lam == chosen or not variant.startswith("fgbg"):
        return variant
    return lambda_variant(variant, lam)


def label_at(variant: str, lam: float | None) -> str:
    """'L_disp + fg/bg (oracle masks), lambda 0.6'."""
    return LABELS[variant] + ("" if lam is None else f", lambda {lam:g}")


@dataclass(frozen=True)
class Comparison:
    """`variant` minus `baseline` on one measure: the verdict's interval (pretraining seeds)
    and the pairs' interval beside it, and the pairs left out (their runs in two classes)."""

    measure: str
    by_seed: Difference          # UNIT_PRETRAINING: the verdict's
    by_pair: Difference          # UNIT_RUN: labelled, narrower
    left_out: tuple[str, ...] = ()  # study.runs.crossing_pairs' lines

    @property
    def verdict(self) -> str:
        return self.by_seed.verdict


def compare(study: dict, variant: str, baseline: str, label: str,
            sparse: bool = False) -> Comparison | None:
    """`variant` minus `baseline` on MEASURES[label] over their paired finished runs."""
    a, b, crossed = paired_records(study, seed_pair_names(variant, sparse),
                                   seed_pair_names(baseline, sparse))
    measure = MEASURES[label].of
    by_seed = paired_difference(a, b, measure, UNIT_PRETRAINING)
    if by_seed is None:
        return None
    return Comparison(label, by_seed, paired_difference(a, b, measure, UNIT_RUN), tuple(crossed))


def left_out(study: dict, variant: str, baseline: str, sparse: bool = False) -> list[str]:
    """The pairs of `variant` against `baseline` left out of its comparison because their two
    runs lie in different compute classes, or in another than the comparison's
    (study.runs.paired_records), one line each."""
    return paired_records(study, seed_pair_names(variant, sparse),
                          seed_pair_names(baseline, sparse))[2]


# --- per-bin changes ---------------------------------------------------------------------------

@dataclass(frozen=True)
class BinRow:
    """One depth bin of a comparison: pixel counts and the paired changes of its errors
    (pretraining seeds as the unit)."""

    bin: str
    pixels: float
    pixels_fg: float
    depth: Difference | None          # depth EPE (m), all pixels; None beyond 80 m
    depth_fg: Difference | None
    disparity: Difference | None      # disparity EPE (px)
    disparity_fg: Difference | None


def bin_rows(study: dict, variant: str, baseline: str = BASELINE,
             sparse: bool = False) -> list[BinRow]:
    """The per-bin table of `variant` against `baseline` (empty until both have runs)."""
    runs, base, _ = paired_records(study, seed_pair_names(variant, sparse),
                                   seed_pair_names(baseline, sparse))
    if not runs:
        return []

    def change(b, figure, group):
        return paired_difference(runs, base, depth_bin_measure(b, figure, group).of,
                                 UNIT_PRETRAINING)

    rows = []
    for b in ALL_BINS:
        inside = b != BEYOND  # beyond the last edge: disparity space only
        rows.append(BinRow(
            bin=b,
            pixels=summarize(m["depth_pixels"][b] for m in base.values()).mean,
            pixels_fg=summarize(m["depth_pixels_fg"][b] for m in base.values()).mean,
            depth=change(b, "depth_epe", "all") if inside else None,
            depth_fg=change(b, "depth_epe", "fg") if inside else None,
            disparity=change(b, "epe_by_depth", "all"),
            disparity_fg=change(b, "epe_by_depth", "fg")))
    return rows


# --- the tuning split's lambda curves ------------------------------------------------------------

@dataclass(frozen=True)
class CurvePoint:
    """A tuning variant's mean over its runs, with the interval over pretraining seeds (each
    the mean of its finetunings) and, labelled, over the runs."""

    mean: float
    by_seed: tuple[float, float] | None
    by_run: tuple[float, float] | None
    seeds: tuple[int, ...]  # the pretraining seeds of its runs
    runs: int


def curve_point(runs: dict, label: str) -> CurvePoint | None:
    measure = MEASURES[label].of
    values = {key: measure(m) for key, m in runs.items()}
    if not values or None in values.values():
        return None
    per_seed: dict[int, list[float]] = {}
    for (p, _), value in values.items():
        per_seed.setdefault(p, []).append(value)
    seed_means = [summarize(v).mean for v in per_seed.values()]
    return CurvePoint(summarize(seed_means).mean, summarize(seed_means).interval,
                      summarize(values.values()).interval, tuple(sorted(per_seed)), len(values))


def lambda_curve(study: dict, label: str) -> dict[str, CurvePoint | None]:
    """'0', '0.2', ..., 'disp', 'disp-depth' -> the tuning split's CurvePoint of `label`."""
    curve = {f"{lam:g}": curve_point(tuning_by_seed_pair(study, lam), label)
             for lam in LAMBDA_GRID}
    for reference in ("disp", "disp-depth"):
        curve[reference] = curve_point(tuning_by_seed_pair(study, None, reference), label)
    return curve


def best_on_curve(curve: dict[str, CurvePoint | None]) -> float | None:
    """The grid's lambda of lowest mean (the lower at a tie); None while a point is missing."""
    points = {lam: curve[f"{lam:g}"] for lam in LAMBDA_GRID}
    if any(p is None for p in points.values()):
        return None
    return best_lambda({lam: p.mean for lam, p in points.items()})


def against_best(study: dict, label: str, best: float) -> dict[float, Difference]:
    """Each other lambda of the grid minus the best one on the tuning split (pretraining seeds
    as the unit): does the best lambda beat it?"""
    out = {}
    for lam in LAMBDA_GRID:
        if lam != best:
            runs, base, _ = paired_records(study, tuning_names(lam), tuning_names(best))
            d = paired_difference(runs, base, MEASURES[label].of, UNIT_PRETRAINING)
            if d is not None:
                out[lam] = d
    return out


def lambda_identified(study: dict, label: str, best: float | None) -> bool:
    """Whether the tuning curve identifies `best`: every other lambda of the grid shown higher
    than it on `label` (pretraining seeds as the unit)."""
    if best is None:
        return False
    others = against_best(study, label, best)
    return len(others) == len(LAMBDA_GRID) - 1 and all(
        d.verdict == SHOWN_HIGHER for d in others.values())


# --- the expected directions ---------------------------------------------------------------------

def expected_directions(study: dict, lam: float | None,
                        sparse: bool = False) -> list[Expectation]:
    """The first round's expected directions, checked on the finished runs: the verdict rests
    on the pretraining seeds, the pairs' beside it."""
    checks = []

    def add(expectation, variant, baseline, label, judge, relative=True):
        c = compare(study, variant, baseline, label, sparse)
        if c is not None:
            checks.append(Expectation(expectation, c.by_seed, judge(c.by_seed), relative,
                                      MEASURES[label].difference_unit, c.by_pair,
                                      judge(c.by_pair), c.left_out))

    add(f"L_disp + L_depth: 60-80 m depth EPE -{LONG_RANGE_GAIN:g} % or better against L_disp",
        "disp-depth", BASELINE, "depth EPE 60-80 m", lambda d: expect_lower(d, LONG_RANGE_GAIN))
    add(f"L_disp + L_depth: 0-20 m depth EPE within +-{NEAR_RANGE_BAND:g} % of L_disp's (the "
        "whole interval)", "disp-depth", BASELINE, "depth EPE 0-20 m",
        lambda d: expect_within(d, NEAR_RANGE_BAND, NEAR_RANGE_BAND))
    if lam is not None:
        add(f"the fg/bg split (lambda {lam:g}) lowers D1 fg against the unsplit depth loss",
            "fgbg", "disp-depth", "D1 fg", expect_lower, relative=False)
        add(f"L_disp + fg/bg (lambda {lam:g}): D1 all no more than {D1_ALL_LIMIT:g} % "
            "(relative) above L_disp's (the whole interval)", "fgbg", BASELINE, "D1 all",
            lambda d: expect_within(d, D1_ALL_LIMIT))
    return checks


# --- mask sources compared at one lambda --------------------------------------------------------

# the measures and the (variant, baseline) pairs of the sources' tables and the answer
SEMANTIC_MEASURES = ("D1 fg", "D1 all", "D1 bg", "depth EPE 50-80 m, fg",
                     "disparity EPE 50-80 m, fg", "depth EPE 60-80 m")


WEIGHTED_PAIRS = (("fgbg", "fgbg-background-matched"), ("fgbg-oracle", "fgbg-background-matched"),
                  ("fgbg-oracle", "fgbg"), ("fgbg", "disp-depth"))
# the paper's lambda adds the third round's pooled control
PAPER_LAMBDA_PAIRS = WEIGHTED_PAIRS[:2] + (
    ("fgbg", "fgbg-background-matched-pooled"),
    ("fgbg-oracle", "fgbg-background-matched-pooled")) + WEIGHTED_PAIRS[2:]
CHOSEN_PAIRS = WEIGHTED_PAIRS + (("fgbg", "fgbg-depth-matched-any"),)
VARIANTS = tuple(LABELS)  # every variant the study runs, in the tables' order
