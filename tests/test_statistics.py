"""The one statistics module (study/statistics.py): the t interval, pairing by seeds with the
pretraining seed or the run as the unit, the one verdict rule, expectations with a size, and a
check that no other module computes an interval or a verdict of its own."""

from __future__ import annotations

import math
import re
import statistics as stats
from pathlib import Path

import pytest

from study.statistics import (
    UNIT_PRETRAINING,
    UNIT_RUN,
    expect_lower,
    expect_within,
    log_ratio_interval,
    paired_difference,
    t_interval,
    t_quantile,
    two_run_interval,
    units_needed,
    verdict,
)

PROJECT = Path(__file__).resolve().parents[1]


def value(m):
    return m["x"]


def runs(values: dict) -> dict:
    return {key: {"x": v} for key, v in values.items()}


def test_the_t_interval_of_three_values_has_two_degrees_of_freedom():
    low, high = t_interval([1.0, 2.0, 3.0])
    half = 4.303 * 1.0 / math.sqrt(3)
    assert (low, high) == pytest.approx((2.0 - half, 2.0 + half))
    assert t_interval([1.0]) is None and t_interval([]) is None
    assert t_quantile(40) == t_quantile(30)  # beyond the table: the next smaller listed


def test_one_rule_a_direction_is_shown_only_when_the_interval_excludes_zero():
    assert verdict((-2.0, -0.1)) == "lower"
    assert verdict((0.1, 2.0)) == "higher"
    assert verdict((-0.1, 2.0)) == "not shown"
    assert verdict(None) == "too few runs"


def test_the_pretraining_seed_is_the_unit_its_finetunings_averaged_first():
    # pretraining 0 moves the difference by -3, pretraining 1 by +0.5: the pairs look tight
    # within each pretraining, but the pretrainings disagree
    base = runs({(p, f): 10.0 for p in (0, 1) for f in (0, 1, 2)})
    variant = runs({(p, f): 10.0 + (-3.0 if p == 0 else 0.5) + 0.01 * f
                    for p in (0, 1) for f in (0, 1, 2)})
    by_seed = paired_difference(variant, base, value, UNIT_PRETRAINING)
    by_pair = paired_difference(variant, base, value, UNIT_RUN)
    assert by_seed.samples == pytest.approx([-2.99, 0.51])
    assert by_seed.by_pretraining == pytest.approx({0: -2.99, 1: 0.51})
    assert by_seed.n == 2 and by_pair.n == 6
    assert by_seed.counted() == "2 pretraining seeds" and by_pair.counted() == "6 pairs"
    assert by_seed.verdict == "too few comparable pairs"  # two pretraining seeds: no direction
    assert by_pair.interval[1] - by_pair.interval[0] < by_seed.interval[1] - by_seed.interval[0]


def test_a_direction_needs_three_units_however_narrow_two_are():
    base = runs({0: 10.0, 1: 10.0, 2: 10.0})
    two = paired_difference(runs({0: 8.0, 1: 8.01}), base, value, UNIT_RUN)
    assert two.interval[1] < 0 and two.verdict == "too few comparable pairs"
    assert two.direction() == 0 and expect_lower(two) == "too few comparable pairs"
    assert expect_within(two, 50) == "too few comparable pairs"
    three = paired_difference(runs({0: 8.0, 1: 8.01, 2: 7.99}), base, value, UNIT_RUN)
    assert three.verdict == "lower" and three.direction() == -1


def test_an_expected_size_is_judged_on_the_bound_nearest_zero():
    base = runs({0: 10.0, 1: 10.0, 2: 10.0})
    # -20 % on the mean, but the interval reaches about -8 %: the size is not shown
    wide = paired_difference(runs({0: 7.5, 1: 8.5, 2: 8.0}), base, value, UNIT_RUN)
    assert wide.relative == pytest.approx(-20.0) and wide.relative_interval[1] > -15
    assert expect_lower(wide, 15) == "shown; not shown to reach 15 %"
    narrow = paired_difference(runs({0: 7.9, 1: 8.1, 2: 8.0}), base, value, UNIT_RUN)
    assert narrow.relative_interval[1] < -15 and expect_lower(narrow, 15) == "holds"


def test_the_units_needed_are_where_the_interval_would_exclude_zero():
    # D1 fg per pretraining seed, oracle - control at lambda 0.6 (docs/RESULTS.md): 4 seeds
    assert units_needed([-1.58, -3.95, -2.34]) == 4
    assert units_needed([-2.29, -3.95, -2.55]) == 3  # shown already: MIN_UNITS
    assert units_needed([0.71, 0.00, 0.22]) == 8
    assert units_needed([1.0, -1.0]) is None and units_needed([2.0]) is None


def test_pairs_are_the_keys_both_have_with_the_measure():
    base = runs({0: 10.0, 1: 11.0, 2: 12.0})
    variant = {0: {"x": 9.0}, 1: {"x": None}, 3: {"x": 1.0}}
    d = paired_difference(variant, base, value, UNIT_RUN)
    assert d.keys == [0] and d.diffs == [-1.0] and d.interval is None
    assert d.verdict == "too few comparable pairs"
    assert paired_difference({5: {"x": 1.0}}, base, value) is None


def test_relative_change_and_its_interval_are_in_percent_of_the_baseline():
    base = runs({0: 10.0, 1: 10.0, 2: 10.0})
    variant = runs({0: 8.0, 1: 8.2, 2: 7.8})
    d = paired_difference(variant, base, value, UNIT_RUN)
    assert d.relative == pytest.approx(-20.0)
    low, high = d.relative_interval
    assert low == pytest.approx(10 * d.interval[0]) and high == pytest.approx(10 * d.interval[1])


def test_expectations_hold_only_where_the_rule_shows_the_direction():
    base = runs({0: 10.0, 1: 10.0, 2: 10.0})
    big = paired_difference(runs({0: 8.0, 1: 8.2, 2: 7.8}), base, value, UNIT_RUN)     # -20 %
    small = paired_difference(runs({0: 9.5, 1: 9.6, 2: 9.4}), base, value, UNIT_RUN)   # -5 %
    noise = paired_difference(runs({0: 9.0, 1: 11.0, 2: 10.2}), base, value, UNIT_RUN)
    worse = paired_difference(runs({0: 11.0, 1: 11.2, 2: 10.8}), base, value, UNIT_RUN)
    assert expect_lower(big, 15) == "holds"
    assert expect_lower(small, 15) == "shown; not shown to reach 15 %"
    assert expect_lower(small) == "holds"
    assert expect_lower(noise, 15) == "not shown"
    assert expect_lower(worse) == "fails"
    assert expect_within(small, 10, 10) == "holds"
    assert expect_within(big, 5, 5) == "fails (lower)"
    assert expect_within(worse, 5) == "fails (higher)"
    assert expect_within(noise, 5) == "not shown"


def test_two_single_runs_take_the_spread_of_other_runs_and_ratios_are_geometric():
    low, high = two_run_interval(1.0, spread=0.5, spread_runs=3)
    assert (high - low) / 2 == pytest.approx(4.303 * 0.5 * math.sqrt(2))
    ratios = [2.0, 2.2, 1.8, 2.1]
    low, high = log_ratio_interval(ratios)
    centre = math.exp(stats.fmean(math.log(r) for r in ratios))
    assert low < centre < high and low * high == pytest.approx(centre ** 2)


# what computing an interval or a verdict looks like in code
OWN_STATISTICS = re.compile(r"stdev\(|pstdev\(|T_QUANTILE|t_quantile\(|\.std\(|np\.std|"
                            r"scipy\.stats|sqrt\(len\(|def t_interval|def verdict\(\w*interval")


def test_no_other_module_computes_an_interval_or_a_verdict():
    offenders = []
    for folder in ("pipeline", "stages", "study", "scripts", "bench"):
        for path in sorted((PROJECT / folder).rglob("*.py")):
            if path == PROJECT / "study" / "statistics.py":
                continue
            for number, line in enumerate(path.read_text().splitlines(), 1):
                if OWN_STATISTICS.search(line):
                    offenders.append(f"{path.relative_to(PROJECT)}:{number}: {line.strip()}")
    assert not offenders, "compute intervals and verdicts in study/statistics.py:\n" + \
        "\n".join(offenders)


def test_every_report_takes_its_statistics_from_the_one_module():
    for module in ("ablations/page", "decisive/findings", "precision/page", "tables"):
        text = (PROJECT / "study" / f"{module}.py").read_text()
        assert "from study.statistics import" in text, module
    assert "from study.statistics import" in (PROJECT / "bench" / "bench_common.py").read_text()
