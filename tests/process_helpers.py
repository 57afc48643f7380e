"""Killing a test's training subprocess at a known point (the resume-after-kill tests)."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path


def kill_once_exists(process: subprocess.Popen, marker: Path, poll_s: float = 0.05,
                     timeout_s: float = 300) -> None:
    """SIGKILL `process` as soon as the file `marker` exists; fail, showing its stderr, if it
    exits first or the file does not appear within timeout_s."""
    try:
        deadline = time.monotonic() + timeout_s
        while not marker.exists():
            assert process.poll() is None, process.stderr.read().decode()
            assert time.monotonic() < deadline, f"the subprocess never wrote {marker}"
            time.sleep(poll_s)
    finally:
        os.kill(process.pid, signal.SIGKILL)
        process.wait()
        process.stderr.close()
    assert process.returncode == -signal.SIGKILL
