"""The decisive study's numbers: differences between variants with 95 % intervals, per-bin
errors, the verdicts of the expected directions, the lambda curve of the tuning split, cost.

Runs are paired by their seeds: a variant's run pretrained from seed p and finetuned from seed f
is compared with the baseline's run of the same (p, f), which started from the same initial
weights and saw the same crops in the same order; only the loss (and the masks) differ.

The interval: Student's t over the paired differences of all (p, f) pairs (6 = 2 pretraining x
3 finetuning seeds in the full study), taken as independent. The three finetunings of one
pretraining share it, so if the pretraining seed moves a difference more than the finetuning
seed does, this interval is too narrow; each difference therefore also keeps the mean of each
pretraining seed, and the report shows them, so that a reader sees when the two pretrainings
disagree. A direction is "shown" (lower / higher) only when the interval excludes zero;
otherwise it is "not shown", whatever the mean says.

A study is read by study.analysis.read_study (run name -> {"metrics", "run", ...}).
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass

from study.analysis import BEYOND, BINS, relative, t_interval
from study.decisive import (
    CONTROL_VARIANTS,
    FINETUNE_SEEDS,
    MAIN_VARIANTS,
    PRETRAIN_SEEDS,
    main_name,
    tuning_variant,
)
from study.experiments import LAMBDA_GRID, run_name

LABELS = {"disp": "L_disp", "disp-depth": "L_disp + L_depth",
          "fgbg": "L_disp + fg/bg (detector masks)",
          "fgbg-oracle": "L_disp + fg/bg (oracle masks)",
          "fgbg-depth-matched-any": "L_disp + fg/bg (depth-matched random masks)"}
VARIANTS = (*MAIN_VARIANTS, *CONTROL_VARIANTS)
BASELINE = "disp"
ALL_BINS = (*BINS, BEYOND)
# the ranges of the expected directions
NEAR, LONG = ("0-10", "10-20"), ("60-70", "70-80")
# the thresholds: the depth loss's long-range gain, its near-range band, D1 all's limit
LONG_RANGE_GAIN = -12.0
NEAR_RANGE_BAND = 5.0
D1_ALL_LIMIT = 2.0


# --- measures ----------------------------------------------------------------------------------

def group_key(figure: str, group: str) -> str:
    """evaluate.json's key of a per-bin figure for a pixel group: depth_epe, depth_epe_fg, ..."""
    return figure if group == "all" else f"{figure}_{group}"


def pooled(metrics: dict, figure: str, bins, group: str = "all") -> float | None:
    """A per-bin mean (depth_epe, epe_by_depth, ...) of `group`'s pixels pooled over `bins`,
    weighted by their pixel counts; None when they hold no pixel."""
    counts = metrics[group_key("depth_pixels", group)]
    values = metrics[group_key(figure, group)]
    total = sum(counts[b] for b in bins)
    if total == 0 or any(values[b] is None for b in bins if counts[b]):
        return None
    return sum(values[b] * counts[b] for b in bins if counts[b]) / total


def measure(figure: str, bins, group: str = "all"):
    """A function metrics -> the pooled per-bin `figure` of `group` over `bins`."""
    return lambda m: pooled(m, figure, bins, group)


# the scalar measures the report's checks and tables use: label -> (function, unit)
MEASURES = {
    "D1 all": (lambda m: m["d1"]["all"], "%"),
    "D1 fg": (lambda m: m["d1"]["fg"], "%"),
    "D1 bg": (lambda m: m["d1"]["bg"], "%"),
    "EPE all": (lambda m: m["epe"]["all"], "px"),
    "depth EPE 0-20 m": (measure("depth_epe", NEAR), "m"),
    "depth EPE 60-80 m": (measure("depth_epe", LONG), "m"),
    "depth EPE 60-80 m, fg": (measure("depth_epe", LONG, "fg"), "m"),
    "disparity EPE 60-80 m": (measure("epe_by_depth", LONG), "px"),
    "disparity EPE > 80 m": (measure("epe_by_depth", (BEYOND,)), "px"),
}


# --- the runs ----------------------------------------------------------------------------------

def runs_of(study: dict, variant: str, sparse: bool = False) -> dict[tuple[int, int], dict]:
    """(pretrain seed, finetune seed) -> metrics of `variant`'s finished runs."""
    runs = {}
    for p in PRETRAIN_SEEDS:
        for f in FINETUNE_SEEDS:
            entry = study.get(main_name(variant, p, f, sparse))
            if entry is not None:
                runs[(p, f)] = entry["metrics"]
    return runs


def tuning_runs_of(study: dict, variant: str) -> dict[int, dict]:
    """finetune seed -> metrics of a tuning variant's runs (tune-disp, tune-fgbg-l02, ...)."""
    return {f: study[run_name(variant, f)]["metrics"] for f in FINETUNE_SEEDS
            if run_name(variant, f) in study}


# --- differences -------------------------------------------------------------------------------

@dataclass(frozen=True)
class Difference:
    """A variant minus a baseline, pair by pair, in the measure's unit and in % of the
    baseline's mean."""

    pairs: list            # the seed pairs with both runs
    diffs: list[float]     # variant - baseline, one per pair
    base: float            # the baseline's mean over those pairs
    mean: float
    interval: tuple[float, float] | None      # 95 % t over the pairs (None for one pair)
    by_pretraining: dict[int, float]          # the mean difference of each pretraining seed

    @property
    def relative(self) -> float | None:
        return relative(self.base + self.mean, self.base)

    @property
    def relative_interval(self) -> tuple[float, float] | None:
        if self.interval is None or self.base == 0:
            return None
        return tuple(100.0 * bound / self.base for bound in self.interval)

    def direction(self) -> int:
        """-1 / +1 when the variant is shown lower / higher (its interval excludes zero), else 0."""
        if self.interval is None:
            return 0
        low, high = self.interval
        return -1 if high < 0 else 1 if low > 0 else 0


def difference(variant_runs: dict, base_runs: dict, measure_of) -> Difference | None:
    """The paired difference of `measure_of` between two variants' runs (keyed alike); None
    when no pair has the measure in both."""
    pairs = [key for key in sorted(set(variant_runs) & set(base_runs))
             if measure_of(variant_runs[key]) is not None and measure_of(base_runs[key]) is not None]
    if not pairs:
        return None
    diffs = [measure_of(variant_runs[k]) - measure_of(base_runs[k]) for k in pairs]
    by_pretraining = {}
    for key, diff in zip(pairs, diffs):
        by_pretraining.setdefault(key[0] if isinstance(key, tuple) else 0, []).append(diff)
    return Difference(pairs=pairs, diffs=diffs,
                      base=statistics.fmean(measure_of(base_runs[k]) for k in pairs),
                      mean=statistics.fmean(diffs), interval=t_interval(diffs),
                      by_pretraining={p: statistics.fmean(v) for p, v in by_pretraining.items()})


def compare(study: dict, variant: str, baseline: str, label: str,
            sparse: bool = False) -> Difference | None:
    """`variant` minus `baseline` on MEASURES[label] over their paired runs."""
    return difference(runs_of(study, variant, sparse), runs_of(study, baseline, sparse),
                      MEASURES[label][0])


# --- per-bin errors ----------------------------------------------------------------------------

@dataclass(frozen=True)
class BinRow:
    """One depth bin of a comparison: pixel counts and the paired changes of its errors."""

    bin: str
    pixels: float                  # mean pixel count of the bin (all), over the base's runs
    pixels_fg: float
    depth: Difference | None       # depth EPE (m), all pixels; None beyond 80 m
    depth_fg: Difference | None
    disparity: Difference | None   # disparity EPE (px) of the bin's pixels
    disparity_fg: Difference | None


def bin_rows(study: dict, variant: str, baseline: str = BASELINE,
             sparse: bool = False) -> list[BinRow]:
    """The per-bin table of `variant` against `baseline` (empty until both have runs)."""
    runs, base = runs_of(study, variant, sparse), runs_of(study, baseline, sparse)
    if not set(runs) & set(base):
        return []
    rows = []
    for b in ALL_BINS:
        def change(figure, group, b=b):
            return difference(runs, base, measure(figure, (b,), group))
        depth_shown = b != BEYOND  # beyond the last edge: disparity space only
        rows.append(BinRow(
            bin=b,
            pixels=statistics.fmean(m["depth_pixels"][b] for m in base.values()),
            pixels_fg=statistics.fmean(m["depth_pixels_fg"][b] for m in base.values()),
            depth=change("depth_epe", "all") if depth_shown else None,
            depth_fg=change("depth_epe", "fg") if depth_shown else None,
            disparity=change("epe_by_depth", "all"),
            disparity_fg=change("epe_by_depth", "fg")))
    return rows


# --- the expected directions ---------------------------------------------------------------------

@dataclass(frozen=True)
class Verdict:
    """One expected direction: what was measured and whether it holds."""

    expectation: str
    measured: str
    verdict: str   # holds | not shown | fails, with the direction where a band is missed


def interval_words(d: Difference, unit: str) -> str:
    ci = "" if d.interval is None else f" [{d.interval[0]:+.2f}, {d.interval[1]:+.2f}]"
    return f"{d.mean:+.2f} {unit}{ci} ({len(d.pairs)} pairs)"


def relative_words(d: Difference) -> str:
    ci = d.relative_interval
    bounds = "" if ci is None else f" [{ci[0]:+.1f}, {ci[1]:+.1f}]"
    return f"{d.relative:+.1f} %{bounds} ({len(d.pairs)} pairs)"


def lower_check(d: Difference | None, expectation: str, unit: str) -> Verdict | None:
    """'the variant is lower': holds when shown lower, fails when shown higher."""
    if d is None:
        return None
    verdict = {-1: "holds", 1: "fails", 0: "not shown"}[d.direction()]
    return Verdict(expectation, interval_words(d, unit), verdict)


def expected_directions(study: dict, lam: float | None, sparse: bool = False) -> list[Verdict]:
    """The issue's expected directions, checked on the finished runs (dense or sparse)."""
    checks = []
    long = compare(study, "disp-depth", BASELINE, "depth EPE 60-80 m", sparse)
    if long is not None:
        shown = long.direction() == -1
        verdict = ("holds" if shown and long.relative <= LONG_RANGE_GAIN else
                   "fails" if long.direction() == 1 else "not shown")
        checks.append(Verdict(f"L_disp + L_depth: 60-80 m depth EPE {LONG_RANGE_GAIN:.0f} % or "
                              "better against L_disp, interval excluding zero",
                              relative_words(long), verdict))
    near = compare(study, "disp-depth", BASELINE, "depth EPE 0-20 m", sparse)
    if near is not None and near.relative_interval is not None:
        low, high = near.relative_interval
        # outside the band either way fails the expectation; say which way (lower is better)
        verdict = ("holds" if -NEAR_RANGE_BAND <= low and high <= NEAR_RANGE_BAND else
                   "fails (higher)" if low > NEAR_RANGE_BAND else
                   "fails (lower)" if high < -NEAR_RANGE_BAND else "not shown")
        checks.append(Verdict(f"L_disp + L_depth: 0-20 m depth EPE within +-{NEAR_RANGE_BAND:.0f} "
                              "% of L_disp's (the whole interval)", relative_words(near), verdict))
    check = lower_check(compare(study, "fgbg", "disp-depth", "D1 fg", sparse),
                        "the fg/bg split lowers D1 fg against the unsplit depth loss", "points")
    checks += [check] if check else []
    d1 = compare(study, "fgbg", BASELINE, "D1 all", sparse)
    if d1 is not None and d1.relative_interval is not None:
        low, high = d1.relative_interval
        verdict = "holds" if high <= D1_ALL_LIMIT else "fails" if low > D1_ALL_LIMIT else "not shown"
        checks.append(Verdict(f"L_disp + fg/bg: D1 all no more than {D1_ALL_LIMIT:.0f} % (relative) "
                              "above L_disp's (the whole interval)", relative_words(d1), verdict))
    if not sparse:
        checks += lambda_checks(study, lam)
    return checks


def lambda_checks(study: dict, lam: float | None) -> list[Verdict]:
    """The tuning split's optimum inside (0, 1). Chosen inside: holds when its D1 all is shown
    lower than at both ends of the grid. Chosen at an end: fails when that end is shown lower
    than every lambda inside; otherwise neither is shown. Paired by finetuning seed (one
    pretraining)."""
    if lam is None:
        return []
    expectation = "lambda's optimum on the tuning split inside (0, 1)"
    ends = (LAMBDA_GRID[0], LAMBDA_GRID[-1])
    chosen = tuning_runs_of(study, tuning_variant(lam))
    others = [end for end in ends if end != lam] if lam not in ends else \
        [inner for inner in LAMBDA_GRID if inner not in ends]
    against = {other: difference(chosen, tuning_runs_of(study, tuning_variant(other)),
                                 MEASURES["D1 all"][0]) for other in others}
    shown = all(d is not None and d.direction() == -1 for d in against.values())
    words = "; ".join(f"against lambda {other:g}: {interval_words(d, 'points')}"
                      for other, d in against.items() if d is not None)
    if lam in ends:
        return [Verdict(f"{expectation} (chosen at an end: is it lower than every lambda inside?)",
                        f"chosen lambda {lam:g}; {words}", "fails" if shown else "not shown")]
    return [Verdict(f"{expectation}, lower D1 all than both ends",
                    f"chosen lambda {lam:g}; {words}", "holds" if shown else "not shown")]


# --- the lambda curve (tuning split) -------------------------------------------------------------

@dataclass(frozen=True)
class CurvePoint:
    """A tuning run's mean over finetuning seeds and its 95 % t interval (None for one seed)."""

    mean: float
    interval: tuple[float, float] | None
    seeds: int


def curve_point(runs: dict[int, dict], measure_of) -> CurvePoint | None:
    values = [measure_of(m) for m in runs.values()]
    if not values or None in values:
        return None
    return CurvePoint(statistics.fmean(values), t_interval(values), len(values))


def lambda_curve(study: dict, label: str) -> dict[str, CurvePoint | None]:
    """'0', '0.2', ..., 'disp', 'disp-depth' -> the tuning split's CurvePoint of MEASURES[label]."""
    measure_of = MEASURES[label][0]
    curve = {f"{lam:g}": curve_point(tuning_runs_of(study, tuning_variant(lam)), measure_of)
             for lam in LAMBDA_GRID}
    for reference in ("disp", "disp-depth"):
        curve[reference] = curve_point(tuning_runs_of(study, tuning_variant(None, reference)),
                                       measure_of)
    return curve
