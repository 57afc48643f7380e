"""The study runner on DVC's queue (`dvc queue start -j 1`) against the former loop of
`dvc exp run` in the workspace, one experiment after another: wall seconds for the same runs.

    python bench/bench_queue.py [--experiments 2] [--repeats 2] [--output bench/results/queue.json]

Both sides run finetuning experiments (`-S loss.lambda=...`, each lambda new, so DVC's run cache
never hands one side the other's result) on a copy of the pipeline at the tiny recipe's sizes
(recipes/tiny.yaml) in a temporary git repository, after one `dvc repro` there: the comparison is of what DVC adds around the
training (the queue copies the repository into a temporary workspace per experiment and
restores the unchanged stages there), which weighs most where the training is short. The two
sides alternate, the order flipping every repeat.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from bench_common import PROJECT, machine_description, write_report

from study.recipes import set_flags
from study.runner import DONE, experiments_state, start_workers
from study.tiny_project import make_tiny_project, project_environment, run


def tiny_project(root: Path, env: dict) -> None:
    make_tiny_project(root, env)
    for command in (["dvc", "repro", "-q"], ["git", "add", "-A"], ["git", "commit", "-qm", "repro"]):
        run(command, root, env)


def loop(root: Path, env: dict, lambdas: list[float], tag: str) -> float:
    """The former runner: one `dvc exp run` after another in the workspace."""
    started = time.perf_counter()
    for k, lam in enumerate(lambdas):
        run(["dvc", "exp", "run", "-q", "-n", f"{tag}{k}", *set_flags({"loss.lambda": lam})],
            root, env)
    seconds = time.perf_counter() - started
    run(["git", "checkout", "--", "params.yaml", "dvc.lock"], root, env)
    run(["dvc", "checkout", "-q"], root, env)
    return seconds


def queue(root: Path, env: dict, lambdas: list[float], tag: str) -> float:
    """The runner now: queue them all, one worker, until every one has finished."""
    started = time.perf_counter()
    names = [f"{tag}{k}" for k in range(len(lambdas))]
    for name, lam in zip(names, lambdas):
        run(["dvc", "exp", "run", "--queue", "-q", "-n", name, *set_flags({"loss.lambda": lam})],
            root, env)
    start_workers(root, 1)
    while True:
        states = experiments_state(root)
        if all(states.get(name, {}).get("state") == DONE for name in names):
            return time.perf_counter() - started
        if any(states.get(name, {}).get("state") == "failed" for name in names):
            raise SystemExit("bench_queue: a queued experiment failed (dvc queue logs NAME)")
        time.sleep(1)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--experiments", type=int, default=2, help="experiments per side")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--output", type=Path, default=PROJECT / "bench/results/queue.json")
    args = parser.parse_args()
    env = project_environment()
    os.environ.update(env)  # study.runner's `dvc exp show` too: the venv's dvc, no analytics
    seconds = {"loop": [], "queue -j 1": []}
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        tiny_project(root, env)
        count = 0
        for repeat in range(args.repeats):
            sides = [("loop", loop), ("queue -j 1", queue)]
            for name, side in (sides if repeat % 2 == 0 else sides[::-1]):
                lambdas = [round(0.05 + 0.01 * (count + k), 2) for k in range(args.experiments)]
                count += args.experiments
                seconds[name].append(side(root, env, lambdas, f"r{repeat}{name[0]}"))
                print(f"{name}: {seconds[name][-1]:.1f} s for {args.experiments} experiments",
                      flush=True)
    report = {"command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
              "machine": machine_description(), "experiments_per_side": args.experiments,
              "seconds": seconds,
              "per_experiment_median_s": {name: sorted(values)[len(values) // 2] /
                                          args.experiments for name, values in seconds.items()}}
    write_report(args.output, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
