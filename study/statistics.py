"""The one statistics module: paired differences by seed, their 95 % t interval, and the one
verdict rule. Every report (docs/RESULTS*.md, docs/PRECISION.md, two single runs compared,
bench's paired speed ratios) takes its intervals and verdicts from here.

The rule: a direction is shown ("lower" / "higher") only when the 95 % interval excludes zero;
otherwise it is "not shown", whatever the mean says. A paired difference needs MIN_UNITS
samples of its unit (comparable pairs only: study.runs.paired_records leaves out pairs across
compute classes) before it gets a direction; with fewer it is "too few comparable pairs" (with
two, Student's t has one degree of freedom). An expected size ("-12 % or better") holds only
where the interval's bound nearest zero reaches it, not the mean.

Runs are keyed by their seeds: a (pretraining seed, finetuning seed) pair, or one seed. Two
variants' runs of the same key started from the same weights and saw the same crops in the same
order, so their difference is taken key by key. The unit of replication says what counts as
one sample of the interval:

- UNIT_PRETRAINING: the finetunings of one pretraining share it, so a pretraining seed's
  differences are first averaged into one; the interval is Student's t over the pretraining
  seeds (n - 1 degrees of freedom: 2 for three seeds). The honest interval where the
  pretraining seed moves a difference more than the finetuning seed does.
- UNIT_RUN: every key is one sample, taken as independent (for one seed per key, the only
  unit there is; for (p, f) keys the narrower, labelled "N pairs" interval beside the other).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Mapping
from dataclasses import dataclass

UNIT_PRETRAINING = "pretraining seed"
UNIT_RUN = "run"
UNITS = (UNIT_PRETRAINING, UNIT_RUN)
SHOWN_LOWER, SHOWN_HIGHER, NOT_SHOWN, TOO_FEW = "lower", "higher", "not shown", "too few runs"
TOO_FEW_PAIRS = "too few comparable pairs"
# the fewest samples of its unit a paired difference's verdict rests on
MIN_UNITS = 3
# two-sided 95 % quantiles of Student's t by degrees of freedom (a statistical table)
T_QUANTILE_95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365,
                 8: 2.306, 9: 2.262, 10: 2.228, 11: 2.201, 12: 2.179, 13: 2.160, 14: 2.145,
                 15: 2.131, 16: 2.120, 17: 2.110, 18: 2.101, 19: 2.093, 20: 2.086, 25: 2.060,
                 30: 2.042}


def t_quantile(degrees: int) -> float:
    """The two-sided 95 % quantile of Student's t; beyond the table, the next smaller degrees
    listed (a slightly wider interval)."""
    if degrees < 1:
        raise ValueError(f"Student's t needs at least one degree of freedom, got {degrees}")
    return T_QUANTILE_95[max(d for d in T_QUANTILE_95 if d <= degrees)]


def t_interval(values) -> tuple[float, float] | None:
    """The 95 % t interval of the mean of `values` (each one sample); None below two."""
    values = list(values)
    if len(values) < 2:
        return None
    mean = statistics.fmean(values)
    half = t_quantile(len(values) - 1) * statistics.stdev(values) / math.sqrt(len(values))
    return mean - half, mean + half


def two_run_interval(difference: float, spread: float, spread_runs: int) -> tuple[float, float]:
    """The 95 % interval of the difference of two single runs, with the seed spread (sample
    standard deviation) `spread` of `spread_runs` other runs standing for each run's own:
    difference +- t(spread_runs - 1) * spread * sqrt(2)."""
    half = t_quantile(spread_runs - 1) * spread * math.sqrt(2)
    return difference - half, difference + half


def verdict(interval: tuple[float, float] | None) -> str:
    """The one rule: 'lower' / 'higher' where the interval excludes zero, else 'not shown'."""
    if interval is None:
        return TOO_FEW
    low, high = interval
    return SHOWN_LOWER if high < 0 else SHOWN_HIGHER if low > 0 else NOT_SHOWN


def direction(interval: tuple[float, float] | None) -> int:
    """-1 / +1 where the interval is shown below / above zero, else 0."""
    return {SHOWN_LOWER: -1, SHOWN_HIGHER: 1}.get(verdict(interval), 0)


def relative(new: float | None, old: float | None) -> float | None:
    """The change from `old` to `new` in % of `old` (None when either is missing or old is 0)."""
    return None if new is None or old is None or old == 0 else 100.0 * (new - old) / old


@dataclass(frozen=True)
class Summary:
    """A mean over samples with its 95 % t interval and sample standard deviation."""

    mean: float
    interval: tuple[float, float] | None
    sd: float | None
    n: int


def summarize(values) -> Summary | None:
    """The mean of `values`, its interval and standard deviation; None without values."""
    values = list(values)
    if not values:
        return None
    return Summary(statistics.fmean(values), t_interval(values),
                   statistics.stdev(values) if len(values) > 1 else None, len(values))


def pretraining_seed(key) -> int:
    """The pretraining seed of a run's key: the first of a (pretraining, finetuning) pair; a
    single seed is its own."""
    return key[0] if isinstance(key, tuple) else key


@dataclass(frozen=True)
class Difference:
    """A variant minus a baseline, key by key, with the interval of the chosen unit."""

    keys: list                   # the keys with both runs
    diffs: list[float]           # variant - baseline, one per key
    base: float                  # the baseline's mean over those keys
    mean: float                  # the mean difference (over the unit's samples)
    unit: str                    # UNIT_PRETRAINING or UNIT_RUN
    samples: list[float]         # what the interval is over: per pretraining seed, or per key
    interval: tuple[float, float] | None
    by_pretraining: dict[int, float]   # the mean difference of each pretraining seed

    @property
    def n(self) -> int:
        return len(self.samples)

    @property
    def verdict(self) -> str:
        """The one rule on the interval, where MIN_UNITS samples or more carry it."""
        return TOO_FEW_PAIRS if self.n < MIN_UNITS else verdict(self.interval)

    def direction(self) -> int:
        return {SHOWN_LOWER: -1, SHOWN_HIGHER: 1}.get(self.verdict, 0)

    @property
    def relative(self) -> float | None:
        return relative(self.base + self.mean, self.base)

    @property
    def relative_interval(self) -> tuple[float, float] | None:
        if self.interval is None or self.base == 0:
            return None
        return (100.0 * self.interval[0] / self.base, 100.0 * self.interval[1] / self.base)

    def counted(self) -> str:
        """'3 pretraining seeds', '9 pairs' or '3 seeds': how many samples the interval is over."""
        if self.unit == UNIT_PRETRAINING:
            return f"{self.n} pretraining seed{'s' if self.n != 1 else ''}"
        # keyed by one seed each, a sample is a seed; by (pretraining, finetuning), a pair
        sample = "pair" if self.keys and isinstance(self.keys[0], tuple) else "seed"
        return f"{self.n} {sample}{'s' if self.n != 1 else ''}"


def paired_difference(variant_runs: Mapping, base_runs: Mapping, measure: Callable,
                      unit: str = UNIT_PRETRAINING) -> Difference | None:
    """measure(variant) - measure(baseline) over the keys both have (and the measure in both);
    None when there is none. With UNIT_PRETRAINING the interval is over the pretraining seeds'
    mean differences, with UNIT_RUN over the keys."""
    if unit not in UNITS:
        raise ValueError(f"unit '{unit}' is none of {UNITS}")
    keys = [key for key in sorted(set(variant_runs) & set(base_runs))
            if measure(variant_runs[key]) is not None and measure(base_runs[key]) is not None]
    if not keys:
        return None
    diffs = [measure(variant_runs[key]) - measure(base_runs[key]) for key in keys]
    groups: dict[int, list[float]] = {}
    for key, diff in zip(keys, diffs):
        groups.setdefault(pretraining_seed(key), []).append(diff)
    by_pretraining = {seed: statistics.fmean(values) for seed, values in groups.items()}
    samples = list(by_pretraining.values()) if unit == UNIT_PRETRAINING else diffs
    return Difference(keys=keys, diffs=diffs,
                      base=statistics.fmean(measure(base_runs[key]) for key in keys),
                      mean=statistics.fmean(samples), unit=unit, samples=samples,
                      interval=t_interval(samples), by_pretraining=by_pretraining)


def units_needed(samples, most: int = 30) -> int | None:
    """The fewest samples (MIN_UNITS or more) whose 95 % t interval would exclude zero if they
    had the mean and standard deviation of `samples`: a planning figure for how many units
    (pretraining seeds) a comparison needs; None for fewer than two samples, a zero mean, or
    more than `most`."""
    summary = summarize(samples)
    if summary is None or summary.sd is None or summary.mean == 0:
        return None
    for n in range(MIN_UNITS, most + 1):
        if t_quantile(n - 1) * summary.sd / math.sqrt(n) < abs(summary.mean):
            return n
    return None


def log_ratio_interval(ratios) -> tuple[float, float] | None:
    """The 95 % interval of a ratio's geometric mean: the t interval of the mean log ratio,
    exponentiated (paired speed ratios: each pair of adjacent steps gives one ratio)."""
    interval = t_interval(math.log(ratio) for ratio in ratios)
    return None if interval is None else (math.exp(interval[0]), math.exp(interval[1]))


# --- expectations: a direction with a size ------------------------------------------------------
# The reports check expected directions ("L_depth lowers the far-range error by 12 % or more").
# Each is judged by the one rule first: only a direction the interval shows can hold.
HOLDS, FAILS = "holds", "fails"


def expect_lower(d: Difference | None, at_least_percent: float | None = None) -> str | None:
    """'holds' when `d` is shown lower (and, when `at_least_percent` is given, the relative
    interval's bound nearest zero is at least that many % lower), 'fails' when shown higher,
    'shown; not shown to reach N %' when shown lower but the bound nearest zero does not reach N %,
    else the verdict ('not shown', 'too few comparable pairs'); None without a difference."""
    if d is None:
        return None
    shown = d.verdict
    if shown == SHOWN_HIGHER:
        return FAILS
    if shown != SHOWN_LOWER:
        return shown
    bounds = d.relative_interval
    if at_least_percent is not None and not (bounds is not None
                                             and bounds[1] <= -at_least_percent):
        return f"shown; not shown to reach {at_least_percent:g} %"
    return HOLDS


def expect_within(d: Difference | None, below_percent: float,
                  above_percent: float | None = None) -> str | None:
    """'holds' when the whole relative interval of `d` lies within (-above, +below) % (above
    None: no lower limit), 'fails (higher)' / 'fails (lower)' when it lies wholly outside, else
    'not shown'; None without a difference."""
    if d is None:
        return None
    interval = d.relative_interval
    if interval is None or d.n < MIN_UNITS:
        return TOO_FEW_PAIRS
    low, high = interval
    if high <= below_percent and (above_percent is None or low >= -above_percent):
        return HOLDS
    if low > below_percent:
        return f"{FAILS} (higher)"
    if above_percent is not None and high < -above_percent:
        return f"{FAILS} (lower)"
    return NOT_SHOWN
