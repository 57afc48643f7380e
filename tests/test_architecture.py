"""docs/ARCHITECTURE.md's table "The library's rooms" is the map of the library's imports.

Each row names a room (a module or package under pipeline/; a row may name two, as `commands`,
`cli`) and the rooms it imports from. Its "imports from" list is compared with the imports the
room's code has (every `import` statement of its files, at any depth, relative ones too),
in both directions: an edge the code has that the row lacks fails, and so does one the row
names that the code does not have. Third-party names in the column (torch, numpy, OpenCV, ...)
say what a room is for and are not checked; "-" means no room. Imports by a computed name
(`importlib.import_module` in `cli`) are not seen; `cli`'s are of its own row.
"""

from __future__ import annotations

import re
from pathlib import Path

# the module names of a file's import statements (with their parents), as the deps check reads them
from test_dvc_deps import imported_names

PROJECT = Path(__file__).resolve().parents[1]
PIPELINE = PROJECT / "pipeline"
ARCHITECTURE = PROJECT / "docs" / "ARCHITECTURE.md"
TABLE_HEADING = "## The library's rooms"
# third-party libraries the column may name for what a room is for; not checked
THIRD_PARTY = {"torch", "numpy", "OpenCV", "h5py", "tqdm"}


def table_rows(text: str) -> list[list[str]]:
    """The cells of each body row of the first table after TABLE_HEADING."""
    lines = text[text.index(TABLE_HEADING):].splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    rows = []
    for line in lines[start + 2:]:  # past the header and its |---| line
        if not line.startswith("|"):
            break
        rows.append([cell.strip() for cell in line.strip().strip("|").split("|")])
    return rows


def documented_rooms(text: str) -> list[tuple[tuple[str, ...], set[str]]]:
    """Each row as (its room names, in table order; the rooms its "imports from" names)."""
    rows = [(tuple(re.findall(r"`([^`]+)`", cells[0])), cells[-1]) for cells in table_rows(text)]
    names = {name for row_names, _ in rows for name in row_names}
    rooms = []
    for row_names, column in rows:
        assert row_names, f"a row of '{TABLE_HEADING}' names no room in backticks"
        imports = set()
        if column != "-":
            for item in re.sub(r"\([^)]*\)", "", column).split(","):
                word = item.strip().strip("`")
                if word.split(".")[0] in names:
                    imports.add(word.split(".")[0])
                else:
                    assert all(part in THIRD_PARTY for part in word.split("/")), (
                        f"'{word}' in the imports of {row_names} is neither a room nor a known "
                        f"third-party library ({sorted(THIRD_PARTY)})")
        rooms.append((row_names, imports))
    return rooms


def room_of(path: Path) -> str:
    """The room of a file under pipeline/: its top-level module or package."""
    return path.relative_to(PIPELINE).parts[0].removesuffix(".py")


def code_imports(rooms) -> dict[tuple[str, ...], set[str]]:
    """Each row's rooms -> the other rows' rooms its files import (by the first name of a row)."""
    row_of = {name: row for row, _ in rooms for name in row}
    found = {row: set() for row, _ in rooms}
    for path in sorted(PIPELINE.rglob("*.py")):
        if path == PIPELINE / "__init__.py":
            continue
        row = row_of[room_of(path)]
        for name in imported_names(path, PROJECT):
            parts = name.split(".")
            if parts[0] == "pipeline" and len(parts) > 1 and row_of.get(parts[1], row) != row:
                found[row].add(parts[1])
    return found


def edge_differences(rooms, found) -> list[str]:
    """Lines naming each edge the code has that the table lacks, and each the other way."""
    problems = []
    for row, documented in rooms:
        room = ", ".join(row)
        problems += [f"{room} imports from {name}, not in its row"
                     for name in sorted(found[row] - documented)]
        problems += [f"{room}'s row names {name}, which its code does not import"
                     for name in sorted(documented - found[row])]
    return problems


def test_every_module_and_package_of_the_library_is_a_room_of_the_table():
    rooms = documented_rooms(ARCHITECTURE.read_text())
    named = [name for row, _ in rooms for name in row]
    assert len(named) == len(set(named)), "a room is named by two rows"
    actual = {room_of(path) for path in PIPELINE.rglob("*.py") if path != PIPELINE / "__init__.py"}
    assert sorted(actual - set(named)) == [], "modules under pipeline/ missing from the table"
    assert sorted(set(named) - actual) == [], "rooms of the table missing under pipeline/"


def test_each_rooms_imports_from_is_what_its_code_imports():
    rooms = documented_rooms(ARCHITECTURE.read_text())
    assert edge_differences(rooms, code_imports(rooms)) == []


def test_a_room_imports_only_rooms_above_it():
    rooms = documented_rooms(ARCHITECTURE.read_text())
    position = {name: index for index, (row, _) in enumerate(rooms) for name in row}
    upward = [f"{', '.join(row)} -> {name}" for row, documented in rooms for name in documented
              if position[name] >= position[row[0]]]
    assert upward == []


def test_the_check_names_a_missing_and_an_extra_edge():
    text = ARCHITECTURE.read_text()
    rows = documented_rooms(text)
    found = code_imports(rows)
    runtime_row = next(line for line in text.splitlines() if line.startswith("| `runtime` |"))
    assert runtime_row.endswith("| torch, errors, machine |")
    doctored = text.replace(runtime_row, runtime_row.replace(
        "| torch, errors, machine |", "| torch, errors, geometry |"))
    assert edge_differences(documented_rooms(doctored), found) == [
        "runtime imports from machine, not in its row",
        "runtime's row names geometry, which its code does not import",
    ]
