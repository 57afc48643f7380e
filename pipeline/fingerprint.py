"""Content fingerprints: what a result depends on, as short hashes that change when it does.

A training run resumes a checkpoint only when its inputs are the ones the checkpoint was made
from. Params are compared as values; files are compared by content:

- `file_sha256(path)`: one file (a mask cache, init weights, a split list);
- `dataset_manifest(reader)`: the samples a reader serves, in order. Two hashes: `image_ids`
  (which images, in which order: a new split changes it) and `files` (the name relative to the
  root, the size and the sha256 of every file the samples are read from: another dataset at the
  same path, or one changed image, changes it). Reading every byte once costs about a second per
  few hundred MB (docs/WHAT-WE-TRIED.md: 0.13 s for the default pretraining set);
- `source_fingerprint(folder)`: the Python source under a folder (names and contents);
- `training_inputs(reader, masks_path)`: a training set, its mask cache and the code of this
  package, keyed as a training checkpoint records them. The code is among them so that a
  training run after a code change trains again instead of handing back the finished
  checkpoint of the old code as the new code's model.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

READ_BLOCK = 1 << 20
PACKAGE = Path(__file__).resolve().parent  # pipeline/


def file_sha256(path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(READ_BLOCK), b""):
            digest.update(block)
    return digest.hexdigest()


def dataset_manifest(reader) -> dict[str, str]:
    """{"image_ids": sha256 of the ids in order, "files": sha256 of every sample file's
    (relative name, size, content hash)}; `reader` is a pipeline.datasets reader."""
    ids_digest = hashlib.sha256("\n".join(reader.ids).encode()).hexdigest()
    files_digest = hashlib.sha256()
    root = Path(reader.root)
    for image_id in reader.ids:
        for path in reader.files(image_id):
            path = Path(path)
            name = path.relative_to(root) if path.is_relative_to(root) else path
            line = f"{name.as_posix()}\t{path.stat().st_size}\t{file_sha256(path)}\n"
            files_digest.update(line.encode())
    return {"image_ids": ids_digest, "files": files_digest.hexdigest()}


def source_fingerprint(folder) -> str:
    """sha256 of every .py file under `folder`: its name relative to the folder and its
    content, in sorted order (bytecode caches and other files do not count)."""
    folder = Path(folder)
    digest = hashlib.sha256()
    for path in sorted(folder.rglob("*.py")):
        digest.update(f"{path.relative_to(folder).as_posix()}\t{file_sha256(path)}\n".encode())
    return digest.hexdigest()


def training_inputs(reader, masks_path) -> dict[str, str]:
    """Content fingerprints of a training run's inputs: which images (the split), their files,
    the mask cache, and the code of this package (pipeline/). Keys name the input in a
    checkpoint-mismatch message."""
    manifest = dataset_manifest(reader)
    return {"input.image_ids": manifest["image_ids"], "input.image_files": manifest["files"],
            "input.mask_cache": file_sha256(masks_path),
            "input.code": source_fingerprint(PACKAGE)}
