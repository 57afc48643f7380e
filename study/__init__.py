"""The studies: the paper's ablations (docs/RESULTS-<recipe>.md), the decisive study
(docs/RESULTS.md) and the precision study (docs/PRECISION.md), run as DVC experiments on named
recipes and reported from their exported metrics.

It lives beside the library, not in it: `pipeline` knows nothing of DVC or params.yaml, while a
study is made of params.yaml overrides run through `dvc exp run`. It is installed with the
library because its command lines (scripts/studies.py, scripts/report.py, scripts/exp.py) and
bench/ import it: bench's intervals come from its one statistics module.

Bottom up:
- statistics: pairing by seeds, the t interval, the one verdict rule; nothing else computes
  an interval or a verdict (tests/test_statistics.py).
- measures: the one registry of measures of a run's metrics; runs: reading the records;
  tables: Markdown.
- experiments (the paper's ablations) and decisive: the plans, each run's name and overrides;
  recipes: named sets of params (recipes/<name>.yaml) as `dvc exp run -S` flags.
- runner: the runs through DVC's queue, each exported to results/ablation/<recipe>/<run>/.
- ablations_report, decisive_findings + decisive_answer + decisive_report, precision_report, figures,
  mask_statistics: the pages.
"""
