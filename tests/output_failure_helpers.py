"""Making writes fail for real: a read-only folder, a full disk, a `lrstereo` run that meets them.

- `read_only_folder(path)`: the folder's write permission taken away (chmod), and for root, whom
  permissions do not stop, the immutable attribute set too (chattr +i); the test is skipped
  where neither can be done.
- A full disk: the temporary file a write goes to (pipeline.output_files.temporary_path) made a
  link to /dev/full, the Linux device on which every write fails with ENOSPC ("No space left
  on device"); `full_disk_for(target)` in this process, `run_lrstereo(..., full_disk_for=...)`
  in a `lrstereo` subprocess (which links its own temporary, named by its process id, first).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import pytest

from pipeline.output_files import temporary_path

DEV_FULL = Path("/dev/full")

# `lrstereo ARGS...` in a fresh interpreter, after linking the temporary file of the write of
# sys.argv[1] (when not empty) to /dev/full.
_LRSTEREO_WITH_FULL_DISK = """
import os, runpy, sys
from pipeline.output_files import temporary_path
target = sys.argv.pop(1)
if target:
    os.makedirs(os.path.dirname(target), exist_ok=True)
    os.symlink("/dev/full", temporary_path(target))
sys.argv[0] = "lrstereo"
runpy.run_module("pipeline.cli", run_name="__main__", alter_sys=True)
"""


# A write that stops half-way: `python -c STALLED_WRITE TARGET MARKER` fills the temporary of
# TARGET with some bytes, creates MARKER, and waits to be killed (SIGKILL runs no cleanup).
STALLED_WRITE = """
import sys, time
from pathlib import Path
from pipeline.output_files import write_file

def write(temporary):
    temporary.write_bytes(b"half of a file")
    Path(sys.argv[2]).touch()
    time.sleep(600)

write_file(sys.argv[1], write)
"""


@contextmanager
def read_only_folder(path: Path):
    """`path` (a folder) made read-only for this process for the block, then writable again."""
    path = Path(path)
    mode = path.stat().st_mode
    path.chmod(0o555)
    immutable = False
    try:
        if _can_create_a_file_in(path) and shutil.which("chattr"):  # root: permissions do not bind
            immutable = subprocess.run(["chattr", "+i", str(path)], check=False,
                                       capture_output=True).returncode == 0
        if _can_create_a_file_in(path):
            pytest.skip(f"cannot make {path} read-only for this user on this file system")
        yield path
    finally:
        if immutable:
            subprocess.run(["chattr", "-i", str(path)], check=True)
        path.chmod(mode)


def _can_create_a_file_in(folder: Path) -> bool:
    probe = folder / ".write-probe"
    try:
        probe.write_bytes(b"")
    except OSError:
        return False
    probe.unlink()
    return True


def require_dev_full() -> None:
    if not DEV_FULL.exists():
        pytest.skip("/dev/full (a device on which every write fails with ENOSPC) is not here")


@contextmanager
def full_disk_for(target: Path):
    """Every write of `target` by this process fails as on a full disk (see the module doc)."""
    require_dev_full()
    link = temporary_path(target)
    link.parent.mkdir(parents=True, exist_ok=True)
    os.symlink(DEV_FULL, link)
    try:
        yield link
    finally:
        if link.is_symlink():
            link.unlink()


def run_lrstereo(args: list[str], full_disk_for: Path | None = None) -> subprocess.CompletedProcess:
    """`lrstereo ARGS` in a subprocess (text output); with `full_disk_for`, that file's write
    meets a full disk."""
    if full_disk_for is not None:
        require_dev_full()
    target = "" if full_disk_for is None else str(full_disk_for)
    return subprocess.run([sys.executable, "-c", _LRSTEREO_WITH_FULL_DISK, target, *args],
                          check=False, capture_output=True, encoding="utf-8",
                          errors="backslashreplace")


DISKS = ("read-only folder", "full disk")


def run_lrstereo_on(disk: str, args: list[str], target: Path) -> subprocess.CompletedProcess:
    """`lrstereo ARGS` whose write of `target` meets `disk` (one of DISKS): its folder made
    read-only for the run, or the write going to a full disk."""
    if disk == "full disk":
        return run_lrstereo(args, full_disk_for=target)
    with read_only_folder(target.parent):
        return run_lrstereo(args)


def one_error_line(stderr: str, prog: str) -> str:
    """The one `prog: error: ...` line of `stderr`, checked to be its last line and to come
    with no traceback (progress bars may come before it)."""
    assert "Traceback" not in stderr, stderr
    last_line = stderr.strip().splitlines()[-1].split("\r")[-1]
    errors = [line for line in stderr.splitlines() if line.startswith(f"{prog}: error: ")]
    assert errors == [last_line], stderr
    return last_line
