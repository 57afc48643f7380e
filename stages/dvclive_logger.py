"""The training stages' progress log: DVCLive files in results/<phase>/live/.

DVCLiveLogger is the trainer's TrainingLogger (pipeline.engine.trainer) for the pretrain and
finetune stages. Rows: train/loss (the total), train/<part> and train/lr every log_every
steps; epoch/loss, epoch/<part>, epoch/lr and epoch/epoch after each epoch, all at the global
step. The folder is a DVC `persist` output: a resumed run keeps the rows up to the step it
resumes from and drops later ones (logged by a run killed after its last checkpoint), so that
no step appears twice.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

from dvclive import Live

from pipeline.output_files import write_text


class DVCLiveLogger:
    """Log a training run with DVCLive into `live_dir` (metrics and plots, no dvc.yaml)."""

    def __init__(self, live_dir):
        self.live_dir = Path(live_dir)
        self.live = None

    def start(self, resume_step: int) -> None:
        resume = resume_step > 0
        if resume:
            drop_rows_after(self.live_dir, resume_step)
        # the stages declare metrics and plots in dvc.yaml: no dvc.yaml rewrite, no experiment
        self.live = Live(dir=str(self.live_dir), dvcyaml=None, save_dvc_exp=False, resume=resume)
        self.live.step = resume_step

    def log_step(self, step: int, parts: dict[str, float], lr: float) -> None:
        self._log_parts("train", step, parts, lr)

    def log_epoch(self, epoch: int, step: int, parts: dict[str, float], lr: float) -> None:
        self._log_parts("epoch", step, parts, lr)
        self.live.log_metric("epoch/epoch", epoch)
        self.live.make_summary()

    def close(self, ok: bool) -> None:
        """End the log (ok) and close the DVC repository DVCLive opened. Left open after an
        error, the traceback keeps it alive until interpreter shutdown, where its git pack
        files' finalisers fail with "ImportError: sys.meta_path is None" lines after the real
        message."""
        if self.live is None:  # never started
            return
        if ok:
            self.live.end()
        repo = getattr(self.live, "_dvc_repo", None)
        if repo is not None:
            repo.close()

    def _log_parts(self, prefix: str, step: int, parts: dict[str, float], lr: float) -> None:
        """Rows <prefix>/loss (the total), <prefix>/<part>, <prefix>/lr at `step`."""
        self.live.step = step
        for name, value in parts.items():
            self.live.log_metric(f"{prefix}/{'loss' if name == 'total' else name}", value)
        self.live.log_metric(f"{prefix}/lr", lr)


def drop_rows_after(live_dir, step: int) -> None:
    """Remove the DVCLive history rows in `live_dir` logged after `step`."""
    for tsv in (Path(live_dir) / "plots" / "metrics").rglob("*.tsv"):
        with open(tsv, newline="", encoding="utf-8") as handle:
            rows = list(csv.reader(handle, delimiter="\t"))
        if not rows or "step" not in rows[0]:
            continue
        step_column = rows[0].index("step")
        kept = [rows[0]] + [row for row in rows[1:] if int(row[step_column]) <= step]
        text = io.StringIO()
        csv.writer(text, delimiter="\t", lineterminator=os.linesep).writerows(kept)
        write_text(tsv, text.getvalue())  # whole or not at all, as every file here
