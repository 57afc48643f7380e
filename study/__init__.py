"""The studies: the paper's ablations (docs/RESULTS-<profile>.md, written up by
scripts/report.py) and the decisive study (docs/RESULTS.md, scripts/decisive_report.py), their
experiments (run as DVC experiments by scripts/ablation.py) and the analysis of their metrics.

It lives beside the library, not in it: `pipeline` knows nothing of DVC or params.yaml, while
the study is made of params.yaml overrides run through `dvc exp run`.

- experiments: the parts of the study, the name and the overrides of each run, the files a
  finished run's folder holds.
- analysis: a study's metrics records read into plain data; seed means, paired differences,
  trends and the checks of the expected directions computed from them.
- report_text: the Markdown of docs/RESULTS-<profile>.md from the analysis.
- decisive: the decisive study's plan (own-loss pretraining, seeds, tuning split, mask controls,
  sparse ground truth), its chosen lambda and its cost estimate.
- decisive_analysis: its paired differences with intervals, per-bin errors and verdicts.
- decisive_text: docs/RESULTS.md from them, every comparison in words made from its interval.
"""
