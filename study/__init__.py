"""The ablation study of docs/RESULTS.md: its experiments (run as DVC experiments by
scripts/ablation.py) and the analysis of their metrics (written up by scripts/report.py).

It lives beside the library, not in it: `pipeline` knows nothing of DVC or params.yaml, while
the study is made of params.yaml overrides run through `dvc exp run`.

- experiments: the parts of the study, the name and the overrides of each run, the files a
  finished run's folder holds.
- analysis: a study's metrics records read into plain data; seed means, paired differences,
  trends and the checks of the expected directions computed from them.
- report_text: the Markdown of docs/RESULTS.md from the analysis.
"""
