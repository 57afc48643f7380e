"""The one record of an expected direction checked on a study's runs, for every study's page."""

from __future__ import annotations

from dataclasses import dataclass

from study.statistics import Difference
from study.tables import interval_words


@dataclass(frozen=True)
class Expectation:
    """What was expected (words), the difference it rests on and its verdict under the one rule
    (study.statistics), its measured cell's reading (relative %, or in `unit`); where a study
    has a second unit of replication, the difference and verdict by it (`by_pair`) and the pairs
    left out (their runs in two compute classes, or in another than the comparison's)."""

    expectation: str
    difference: Difference
    verdict: str
    relative: bool = True
    unit: str = ""
    by_pair: Difference | None = None
    by_pair_verdict: str | None = None
    left_out: tuple[str, ...] = ()

    @property
    def measured(self) -> str:
        """'-20.0 % [-31.2, -8.8]': the difference with its 95 % interval."""
        return interval_words(self.difference, relative=self.relative, unit=self.unit)
