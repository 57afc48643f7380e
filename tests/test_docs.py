"""The manuals: every link of README.md, docs/ and bench/README.md resolves to a file of the
repository, and README stays a manual of about 200 lines with exactly two set-up commands."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

PROJECT = Path(__file__).resolve().parents[1]
PAGES = [PROJECT / "README.md", PROJECT / "bench" / "README.md",
         *sorted((PROJECT / "docs").glob("*.md"))]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


@pytest.mark.parametrize("page", PAGES, ids=lambda page: str(page.relative_to(PROJECT)))
def test_every_link_resolves(page):
    missing = []
    for target in LINK.findall(page.read_text()):
        if re.match(r"[a-z]+://", target) or target.startswith("#"):
            continue
        path = (page.parent / target.split("#")[0]).resolve()
        if not path.exists():
            missing.append(target)
    assert not missing, f"{page.relative_to(PROJECT)} links to missing files: {missing}"


def test_readme_is_a_manual_with_its_two_commands():
    text = (PROJECT / "README.md").read_text()
    assert len(text.splitlines()) <= 220
    commands = re.findall(r"^bash scripts/\S+\.sh", text, flags=re.MULTILINE)
    assert commands == ["bash scripts/repro.sh", "bash scripts/test.sh"]
    for script in ("repro.sh", "test.sh"):
        assert (PROJECT / "scripts" / script).is_file()
    # provenance belongs in result files: no commit hashes in the manual
    assert not re.search(r"\bcommit [0-9a-f]{7,}\b", text)
