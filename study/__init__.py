"""The studies: each a folder study/<name>/ with one face (study.face.Study: its parts and runs,
its page, its figures), found by study.registry; scripts/studies.py runs them as DVC experiments
on named recipes and scripts/report.py writes their pages from the exported metrics. Today:
ablations (the paper's, docs/RESULTS-<recipe>.md), decisive (docs/RESULTS.md) and precision
(docs/PRECISION.md).

It lives beside the library, not in it: `pipeline` knows nothing of DVC or params.yaml, while a
study is made of params.yaml overrides run through `dvc exp run`. It is installed with the
library because its command lines (scripts/studies.py, scripts/report.py, scripts/exp.py,
scripts/fingerprint.py) and bench/ import it.

What the studies share, bottom up:
- statistics: pairing by seeds, the t interval, the one verdict rule; nothing else computes
  an interval or a verdict (tests/test_statistics.py).
- measures: the one registry of measures of a run's metrics; runs: reading the records;
  tables: Markdown; figures: the one figure saver; pages: writing a page.
- layout: where a recipe's runs live, what a run's folder holds, how runs are named;
  recipes: named sets of params (recipes/<name>.yaml) as `dvc exp run -S` flags.
- runner: the runs through DVC's queue, each exported to results/ablation/<recipe>/<run>/.
- face and registry: the one face of a study and the list of them.
- mask_statistics: what each mask source marks; default_run: README's pictures of the default
  run; tiny_project: a small copy of the pipeline in a temporary git repository (tests, bench,
  the fingerprint).
"""
