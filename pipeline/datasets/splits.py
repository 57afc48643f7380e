"""Split list files: one image id per line, `#` starts a comment.

The KITTI 2015 160/40 train/validation split ships as explicit files in `data/splits/`
(`kitti2015_train.txt`, `kitti2015_val.txt`). PSMNet sliced an unsorted directory listing, so
its split cannot be reproduced; ours is a fixed, documented hold-out (see the files' headers).
`split_path(name)` is the one place that knows where these files live.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from pipeline.io import DataFormatError
from pipeline.output_files import write_text

# data/splits/ of the repository (pipeline/datasets/splits.py -> repository root is 3 levels up).
# The package is installed editable, so this resolves inside the checkout.
SPLITS_DIR = Path(__file__).resolve().parents[2] / "data" / "splits"


def split_path(name: str) -> Path:
    """Repository path of a shipped split list, e.g. `split_path("kitti2015_val")`."""
    path = SPLITS_DIR / f"{name}.txt"
    if not path.is_file():
        shipped = sorted(p.stem for p in SPLITS_DIR.glob("*.txt"))
        raise DataFormatError(path, f"no such split list; shipped lists: {shipped}")
    return path


def read_split(path) -> list[str]:
    """The image ids of a split file, in file order; blank lines and `#` comments skipped."""
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(path, "split file not found")
    ids = []
    seen = set()
    for line_number, line in enumerate(path.read_text().splitlines(), start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        if len(text.split()) != 1:
            raise DataFormatError(path, f"line {line_number}: expected one image id, got {text!r}")
        if text in seen:
            raise DataFormatError(path, f"line {line_number}: image id {text!r} listed twice")
        seen.add(text)
        ids.append(text)
    return ids


def write_split(path, ids: Sequence[str], header: str = "") -> None:
    """Write ids one per line; each line of `header` becomes a `# ` comment line on top."""
    path = Path(path)
    for image_id in ids:
        if not image_id or len(image_id.split()) != 1 or "#" in image_id:
            raise ValueError(f"image id {image_id!r} cannot be written to a split file")
    comment = "".join(f"# {line}".rstrip() + "\n" for line in header.splitlines())
    write_text(path, comment + "".join(f"{image_id}\n" for image_id in ids))

