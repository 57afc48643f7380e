"""runtime.keep_freed_memory: glibc keeps a freed big tensor's pages, so the next one costs no
page faults (pipeline.host_memory). Each case in a fresh process: the setting is process-wide."""

from __future__ import annotations

import platform
import subprocess
import sys
from pathlib import Path

import pytest

PROJECT = Path(__file__).resolve().parents[1]
# a 256 MB tensor, freed, then a 192 MB one: its pages fresh from the kernel, or carved from
# the first one's (a smaller one, because torch asks for aligned memory: the same size again
# needs a few bytes more than the freed block and may not fit it)
SCRIPT = """
import resource, sys, torch
from pipeline.host_memory import keep_freed_memory
if sys.argv[1] == "keep":
    assert keep_freed_memory()

def faults_of_a_big_tensor(megabytes):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    tensor = torch.empty(megabytes * 2**18, dtype=torch.float32)
    tensor.fill_(1.0)
    del tensor
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before

faults_of_a_big_tensor(256)
print(faults_of_a_big_tensor(192))
"""
PAGES = 192 * 2**20 // 4096


def minor_faults(setting: str) -> int:
    done = subprocess.run([sys.executable, "-c", SCRIPT, setting], cwd=PROJECT,
                          capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    return int(done.stdout.split()[-1])


def transparent_huge_pages_always() -> bool:
    try:
        return "[always]" in Path("/sys/kernel/mm/transparent_hugepage/enabled").read_text()
    except OSError:
        return False


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
                    reason="glibc's mallopt")
def test_a_freed_big_tensor_is_kept_for_the_next_one():
    kept, default = minor_faults("keep"), minor_faults("default")
    assert kept < PAGES // 50, (kept, default)
    if not transparent_huge_pages_always():  # 2 MB pages would need 512x fewer faults
        assert default > PAGES // 2, (kept, default)  # glibc's default gives the pages back
