"""The study runner starts DVC's queue worker without tying its own output to the worker's life.

DVC's launcher leaves a process holding `dvc queue start`'s standard output until the worker
ends (it idles about 10 s after its last task). A runner whose output is read through a pipe, as
CI and the tests read it, must return when it is done, not when the worker stops.
"""

import subprocess
import sys
import time

from study.tiny_project import project_environment, run


def worker_count(root, env) -> int:
    status = run(["dvc", "queue", "status"], root, env)
    words = status.split("Worker status: ")[1].split()
    return int(words[0]) + int(words[2])  # "N active, M idle"


def test_starting_the_worker_returns_while_the_worker_lives(tmp_path):
    env = project_environment()
    for command in (["git", "init", "-q"], ["dvc", "init", "-q"],
                    ["git", "commit", "-qm", "dvc init"]):
        run(command, tmp_path, env)
    start = "from pathlib import Path; from study.runner import start_workers; " \
            "start_workers(Path('.'), 1)"
    started = subprocess.run(
        [sys.executable, "-c", start],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300, check=False)
    try:
        assert started.returncode == 0, started.stderr
        assert "Started '1' new experiments task queue worker" in started.stdout
        # the call came back through the pipe while its worker is alive: a call that waited
        # for the pipe's end would come back only once the worker had gone, and no worker
        # would show however long this looks (a slow CPU takes seconds to start one)
        deadline = time.time() + 30
        while worker_count(tmp_path, env) == 0:
            assert time.time() < deadline, "no live worker after the call returned"
            time.sleep(0.5)
    finally:
        run(["dvc", "queue", "stop", "--kill"], tmp_path, env)
