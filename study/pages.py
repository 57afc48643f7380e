"""Writing a study's page: paths as the page and the console show them, and the write itself."""

from __future__ import annotations

from pathlib import Path

# in a study's results folder: a paragraph its page adds at the end
NOTE_FILE = "note.md"


def relative(project: Path, path: Path) -> str:
    """`path` relative to the project where it lies inside it, else as given."""
    path = path.resolve()
    return path.relative_to(project).as_posix() if path.is_relative_to(project) else str(path)


def write_page(project: Path, path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    print(f"wrote {relative(project, path)}")
    return path


def note_of(folder: Path) -> str:
    """The study folder's hand-written note (NOTE_FILE), or ''."""
    note = folder / NOTE_FILE
    return note.read_text().strip() if note.is_file() else ""
