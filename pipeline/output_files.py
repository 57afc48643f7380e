"""The one way the project writes a file: whole or not at all, and a failure said in one line.

Every file a command or stage writes goes through `write_files` or a helper built on it
(`write_file`, `write_bytes`, `write_text`, `write_json`; `atomic_torch_save` in
pipeline.checkpoint_files). For each file:

1. the content goes to a temporary file in the target's folder (a rename is atomic only within
   one file system), named `.<stem>.partial-<pid><suffix>`: hidden, named by the process that
   writes it (two processes writing one target never share a temporary), and with the target's
   suffix (a tool that picks the format by the name sees the right one);
2. the temporary is flushed to disk (fsync), so the renamed file has all its bytes even after a
   power loss;
3. it is renamed over the target (os.replace): a reader sees the old file or the new one,
   never part of one. `write_files` renames only once every file of the set is written, so a
   set (one prediction's outputs) is new as a whole or not at all.

A failure at any step removes the temporaries and leaves the targets as they were. An OSError (a
full disk, a read-only folder, a folder where the file should be, a parent folder that cannot
be made) becomes `OutputFileError`: `cannot write <target>: <reason>; <fix>`, naming the file
the caller asked for (the temporary is named only when a folder stands in its way).

A process killed between steps 1 and 3 (SIGKILL, a power loss) cannot remove its temporary. No
reader takes it for the target (it has another, hidden name), and the next process that writes
into the same folder removes it: on its first write there, every temporary named by a process
id that no longer runs on this machine is deleted (`remove_stale_temporaries`). Only processes
of this machine are seen: a temporary that a process of another machine or container is still
writing into a shared folder would look stale.

What the caller points at is respected. A symbolic link is followed (through every link of a
chain) and its target written as above, so the link stays a link. A character device, a FIFO, a
socket or a process's open file (`/dev/null`, a named pipe, `/dev/stdout` whatever it is) is
written directly, with no temporary and no rename, which would replace the node with a file:
such a write is not atomic. A block device
or a folder where a file is expected is refused by name.

One kind of file is written in place by design: the masks stage's resumable partial cache,
which grows a batch at a time (pipeline.masks.mask_cache_writer); `failures_named` gives its
failed writes the same one-line error.
"""

from __future__ import annotations

import errno
import io
import json
import os
import re
import stat
import sys
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import TextIO

from pipeline.errors import UserError

# `.<stem>.partial-<pid><suffix>`, as temporary_path names it
TEMPORARY_NAME = re.compile(r"\..*\.partial-(?P<pid>[1-9][0-9]*)(\.[^.]*)?")

# What to do about the usual reasons a write fails (by errno), said after the reason.
FIXES = {
    errno.ENOSPC: "free space on that disk, or write the file elsewhere",
    errno.EDQUOT: "free space within your disk quota, or write the file elsewhere",
    errno.EFBIG: "the file is larger than this system lets a process write; write it elsewhere",
    errno.EACCES: "choose a folder you may write to, or change its permissions",
    errno.EPERM: "choose a folder you may write to, or change its permissions",
    errno.EROFS: "write the file to another file system",
}

# Folders this process has cleaned of stale temporaries: each is cleaned once, at its first
# write, so that writing many files into one folder does not list it again for every file.
_cleaned_folders: set[str] = set()


class OutputFileError(UserError):
    """A file could not be written: the file the caller asked for, why, and what to do."""

    def __init__(self, path, reason: str):
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"cannot write {path}: {reason}")

    def __reduce__(self):  # picklable with its arguments: a worker process's error reaches its parent
        return type(self), (self.path, self.reason)


def temporary_path(target) -> Path:
    """Where `target` is written before it is renamed into place (see the module docstring)."""
    target = Path(target)
    return target.with_name(f".{target.stem}.partial-{os.getpid()}{target.suffix}")


def check_output_file(path) -> None:
    """Raise OutputFileError now, before any work, when `path` cannot become a file: it is a
    folder, or a part of its folder path is a file. (Other failures show when writing.)"""
    problem = _path_problem(Path(path))
    if problem is not None:
        raise OutputFileError(path, problem)


def destination(target) -> tuple[Path, bool]:
    """Where a write to `target` goes, and whether directly: a character device, FIFO or socket
    (through links too) or a process's open file (/dev/stdout, /dev/fd/N) as it is (direct); a
    link's final target (written atomically); else `target` itself."""
    target = Path(target)
    try:
        mode = os.stat(target).st_mode
    except OSError as error:  # not there yet (or not to be looked at: the write says why)
        if error.errno == errno.ELOOP:
            raise OutputFileError(target, "its symbolic links form a loop; point it at a "
                                  "file") from error
        mode = None
    if mode is not None and (stat.S_ISCHR(mode) or stat.S_ISFIFO(mode) or stat.S_ISSOCK(mode)):
        return target, True
    if target.is_symlink():
        # /proc/<pid>/fd/N links name an open file, not a path: what they resolve to may be
        # "pipe:[...]", and renaming over the file they show would cut off its writer
        return (target, True) if _names_an_open_file(target) else \
            (Path(os.path.realpath(target)), False)
    return target, False


def _names_an_open_file(link: Path) -> bool:
    """Whether a chain of links passes through a process's file descriptors (/proc/*/fd)."""
    path = link
    for _ in range(40):  # the kernel's own limit on links followed
        if re.fullmatch(r"/proc/[^/]+/fd", os.path.realpath(path.parent)):
            return True
        if not path.is_symlink():
            return False
        path = path.parent / os.readlink(path)  # an absolute link replaces the parent
    return False


def write_files(writers: Mapping[Path, Callable[[Path], None]]) -> None:
    """Write every target through `writers[target](temporary path)`, then rename them all into
    place; when any write fails, no target is changed and no temporary is left. A target that
    is a device, FIFO or socket is written directly once every temporary is written, and a link
    is followed (see the module's doc).

    A writer writes the whole file at the path it is given (and may raise; nothing is kept).
    Raises OutputFileError for an OSError of any step.
    """
    for target in writers:  # before any work, and so before the first rename of the set
        check_output_file(target)
    destinations = {Path(target): destination(target) for target in writers}
    temporaries = {target: temporary_path(path)
                   for target, (path, direct) in destinations.items() if not direct}
    try:
        for target, temporary in temporaries.items():
            with failures_named(target):
                temporary.parent.mkdir(parents=True, exist_ok=True)
                _remove_stale_temporaries_once(temporary.parent)
                writers[target](temporary)
                _flush_to_disk(temporary)
        for target, (path, direct) in destinations.items():
            if direct:
                with failures_named(target):
                    writers[target](path)
        for target, temporary in temporaries.items():
            with failures_named(target):
                os.replace(temporary, destinations[target][0])
    finally:
        for temporary in temporaries.values():
            _remove_if_file(temporary)


def write_file(path, write: Callable[[Path], None]) -> Path:
    """One file through `write(temporary path)` (for writers that need a path: torch.save,
    HDF5); see write_files. Returns the path."""
    write_files({Path(path): write})
    return Path(path)


def messages_stream(path) -> TextIO:
    """Where a command that writes `path` prints its messages: standard error where `path` is
    this process's standard output itself (`--out /dev/stdout | jq .` then reads the file and
    nothing else), else standard output."""
    try:
        same = os.path.samestat(os.stat(path), os.fstat(sys.stdout.fileno()))
    except (OSError, ValueError, AttributeError, io.UnsupportedOperation):
        same = False  # no such file yet, or a standard output without a descriptor (a capture)
    return sys.stderr if same else sys.stdout


def write_bytes(path, data: bytes) -> Path:
    """Write `data` as the whole file `path`, atomically (see write_files)."""
    return write_file(path, lambda temporary: temporary.write_bytes(data))


def write_text(path, text: str) -> Path:
    """Write `text` as UTF-8, atomically (see write_files)."""
    return write_bytes(path, text.encode("utf-8"))


def write_json(path, value) -> Path:
    """Write `value` as indented JSON with a final newline (the project's metrics files)."""
    return write_text(path, json.dumps(value, indent=2) + "\n")


def remove_stale_temporaries(folder) -> list[Path]:
    """Delete the temporaries in `folder` whose writing process no longer runs; their paths.

    Only regular files with a temporary's name are touched. A folder that cannot be listed or
    changed is left alone: a write into it reports why.
    """
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        match = TEMPORARY_NAME.fullmatch(entry.name)
        if match is None or process_is_running(int(match["pid"])):
            continue
        try:
            if stat.S_ISREG(entry.stat(follow_symlinks=False).st_mode):
                os.unlink(entry.path)
                removed.append(Path(entry.path))
        except OSError:
            pass  # gone meanwhile, or a read-only folder
    return removed


@contextmanager
def failures_named(target) -> Iterator[None]:
    """Turn an OSError in the block into OutputFileError naming `target` (write_files' steps,
    and the masks stage's partial cache, written in place by design)."""
    try:
        yield
    except OSError as error:
        raise OutputFileError(target, _reason(error, Path(target))) from error


def process_is_running(pid: int) -> bool:
    """Whether a process of this id runs on this machine (a temporary's writer, say). Where
    that cannot be asked safely, True: what might be in use is kept."""
    if pid == os.getpid():
        return True
    if os.name != "posix":  # no safe check there (os.kill would stop the process): keep it
        return True
    try:
        os.kill(pid, 0)  # signal 0: only asks whether the process exists
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, run by another user
        return True
    return True


# --- the steps ------------------------------------------------------------------------------

def _reason(error: OSError, target: Path) -> str:
    """Why writing `target` failed, and the fix, in words."""
    problem = _path_problem(target)
    if problem is not None:
        return problem
    if error.errno == errno.EISDIR and error.filename is not None:  # not the target: its temporary
        return f"a folder {error.filename} is in the way of its temporary file; remove it"
    number, reason = error.errno, error.strerror or str(error)
    named = re.search(r"errno = (\d+)", reason)  # HDF5 says its errno inside a long message
    if number is None and named:
        number = int(named.group(1))
        reason = os.strerror(number)
    fix = FIXES.get(number)
    reason = " ".join(reason.split())  # one line, whatever the library's message held
    return f"{reason}; {fix}" if fix else reason


def _path_problem(target: Path) -> str | None:
    """What makes `target` impossible as a file path, or None: a folder of that name, or a
    file where one of its folders should be. (None too where that cannot be looked at: the
    write then says why it failed.)"""
    try:
        if target.is_dir():
            return "it is a folder; give a file name, or remove the folder"
        if target.is_block_device():
            return "it is a block device, which a file would overwrite; give a file name"
        for folder in target.parents:
            if folder.exists():
                if not folder.is_dir():
                    return f"{folder} is a file, not a folder; choose another path"
                return None
    except OSError:  # e.g. a folder on the way that may not be looked into
        return None
    return None


def _flush_to_disk(path: Path) -> None:
    # fsync needs an open descriptor; writers such as HDF5 close their own.
    descriptor = os.open(path, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def _remove_if_file(path: Path) -> None:
    """Remove a temporary this process left: a file or a link, never a folder put there."""
    try:
        if path.is_symlink() or path.is_file():
            path.unlink(missing_ok=True)
    except OSError:  # never hide the error that stopped the write
        pass


def _remove_stale_temporaries_once(folder: Path) -> None:
    key = os.path.abspath(folder)
    if key not in _cleaned_folders:
        remove_stale_temporaries(folder)
        _cleaned_folders.add(key)
