"""The one writer (pipeline/output_files.py) on real files: whole or not at all, a failure as
one OutputFileError naming the file, and no temporary left, not even after a kill."""

from __future__ import annotations

import json
import os
import pickle
import stat
import subprocess
import sys

import pytest
import torch
from output_failure_helpers import STALLED_WRITE, full_disk_for, read_only_folder
from process_helpers import kill_once_exists

from pipeline.checkpoint_files import atomic_torch_save
from pipeline.errors import UserError
from pipeline.output_files import (
    OutputFileError,
    check_output_file,
    remove_stale_temporaries,
    temporary_path,
    write_bytes,
    write_file,
    write_files,
    write_json,
    write_text,
)


def names_in(folder) -> list[str]:
    return sorted(path.name for path in folder.iterdir())


def test_files_are_written_whole_into_new_folders_and_no_temporary_stays(tmp_path):
    json_path = write_json(tmp_path / "results" / "metrics.json", {"d1": 1.5, "images": [1, 2]})
    assert json_path.read_text() == '{\n  "d1": 1.5,\n  "images": [\n    1,\n    2\n  ]\n}\n'
    write_text(tmp_path / "results" / "note.txt", "café\n")
    assert (tmp_path / "results" / "note.txt").read_bytes() == "café\n".encode()
    write_bytes(tmp_path / "results" / "note.txt", b"replaced")  # over an existing file
    assert (tmp_path / "results" / "note.txt").read_bytes() == b"replaced"
    assert names_in(tmp_path / "results") == ["metrics.json", "note.txt"]


def test_the_temporary_is_hidden_beside_the_target_and_keeps_its_suffix(tmp_path):
    temporary = temporary_path(tmp_path / "disp_0" / "000000_10.png")
    assert temporary == tmp_path / "disp_0" / f".000000_10.partial-{os.getpid()}.png"


def test_a_full_disk_is_one_error_naming_the_file_and_keeps_the_old_one(tmp_path):
    target = tmp_path / "metrics.json"
    target.write_text("old")
    with full_disk_for(target), pytest.raises(OutputFileError) as raised:
        write_json(target, {"d1": 1.0})
    assert str(raised.value) == (f"cannot write {target}: No space left on device; free space "
                                 "on that disk, or write the file elsewhere")
    assert target.read_text() == "old"
    assert names_in(tmp_path) == ["metrics.json"]  # the temporary (here a link) is gone too
    # without an old file, none is made (no 0-byte file)
    with full_disk_for(tmp_path / "new.json"), pytest.raises(OutputFileError):
        write_json(tmp_path / "new.json", {})
    assert names_in(tmp_path) == ["metrics.json"]


def test_a_torch_save_shares_the_mechanism_and_its_error(tmp_path):
    target = tmp_path / "model.pt"
    atomic_torch_save({"step": 1}, target)
    with full_disk_for(target), pytest.raises(OutputFileError, match="model.pt: No space left"):
        atomic_torch_save({"step": 2, "weights": torch.zeros(1000)}, target)
    assert torch.load(target, weights_only=True) == {"step": 1}
    assert names_in(tmp_path) == ["model.pt"]


def test_a_folder_where_the_file_should_be_is_refused_before_any_work(tmp_path):
    (tmp_path / "metrics.json").mkdir()
    (tmp_path / "metrics.json" / "kept.txt").write_text("mine")
    with pytest.raises(OutputFileError, match="metrics.json: it is a folder; give a file name"):
        check_output_file(tmp_path / "metrics.json")
    with pytest.raises(OutputFileError, match="it is a folder"):
        write_json(tmp_path / "metrics.json", {})
    assert names_in(tmp_path) == ["metrics.json"]
    assert names_in(tmp_path / "metrics.json") == ["kept.txt"]


def test_a_file_where_a_folder_should_be_is_named(tmp_path):
    (tmp_path / "results").write_text("a file")
    target = tmp_path / "results" / "stats" / "metrics.json"
    with pytest.raises(OutputFileError, match=f"{tmp_path / 'results'} is a file, not a folder"):
        check_output_file(target)
    with pytest.raises(OutputFileError, match="is a file, not a folder"):
        write_json(target, {})
    assert (tmp_path / "results").read_text() == "a file"


def test_a_read_only_folder_is_one_error_and_nothing_is_written(tmp_path):
    folder = tmp_path / "results"
    folder.mkdir()
    with read_only_folder(folder), pytest.raises(OutputFileError) as raised:
        write_json(folder / "metrics.json", {})
    message = str(raised.value)
    assert message.startswith(f"cannot write {folder / 'metrics.json'}: ")
    assert "choose a folder you may write to" in message
    assert names_in(folder) == []
    # a parent folder that cannot be made there is the same one line
    with read_only_folder(folder), pytest.raises(OutputFileError, match="deeper.*metrics.json"):
        write_json(folder / "deeper" / "metrics.json", {})


def test_a_set_of_files_is_new_as_a_whole_or_not_at_all(tmp_path):
    first, second = tmp_path / "disparity.png", tmp_path / "points.ply"
    write_files({first: lambda path: path.write_bytes(b"old 1"),
                 second: lambda path: path.write_bytes(b"old 2")})

    def fails(path):
        path.write_bytes(b"half")
        raise ValueError("the encoder failed")

    with pytest.raises(ValueError, match="encoder"):
        write_files({first: lambda path: path.write_bytes(b"new 1"), second: fails})
    assert (first.read_bytes(), second.read_bytes()) == (b"old 1", b"old 2")
    with full_disk_for(second), pytest.raises(OutputFileError, match="points.ply"):
        write_files({first: lambda path: path.write_bytes(b"new 1"),
                     second: lambda path: path.write_bytes(b"new 2")})
    assert (first.read_bytes(), second.read_bytes()) == (b"old 1", b"old 2")
    assert names_in(tmp_path) == ["disparity.png", "points.ply"]


def test_the_error_survives_a_trip_to_a_worker_process_and_back():
    error = pickle.loads(pickle.dumps(OutputFileError("out/x.png", "No space left on device")))
    assert isinstance(error, UserError) and str(error) == "cannot write out/x.png: No space left on device"




def test_a_killed_write_leaves_only_a_hidden_temporary_which_the_next_write_removes(tmp_path):
    out = tmp_path / "out"
    target, marker = out / "000000_10.png", tmp_path / "started"
    writer = subprocess.Popen([sys.executable, "-c", STALLED_WRITE, str(target), str(marker)],
                              stderr=subprocess.PIPE)
    kill_once_exists(writer, marker)
    stale = out / f".000000_10.partial-{writer.pid}.png"
    assert names_in(out) == [stale.name]  # no file under the target's name
    # a temporary of a process that is still running is left alone
    running = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    try:
        busy = out / f".000001_10.partial-{running.pid}.png"
        busy.write_bytes(b"being written")
        write_bytes(out / "other.png", b"new")  # the first write into the folder cleans it
        assert names_in(out) == [busy.name, "other.png"]
    finally:
        running.kill()
        running.wait()
    assert remove_stale_temporaries(out) == [busy]
    assert names_in(out) == ["other.png"]


def test_only_temporaries_of_stopped_processes_are_removed(tmp_path):
    finished = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                              capture_output=True, text=True, check=True)
    stopped_pid = int(finished.stdout)
    kept = {".notes.txt", f"notes.partial-{stopped_pid}.txt", f".x.partial-{os.getpid()}.png",
            ".x.partial-abc.png"}
    for name in kept:
        (tmp_path / name).write_text("keep")
    (tmp_path / f".x.partial-{stopped_pid}").mkdir()  # a folder of that name: not ours
    stale = tmp_path / f".x.partial-{stopped_pid}.png"
    stale.write_text("stale")
    assert remove_stale_temporaries(tmp_path) == [stale]
    assert set(names_in(tmp_path)) == kept | {f".x.partial-{stopped_pid}"}


def test_a_writer_that_needs_a_path_gets_the_temporary(tmp_path):
    def write(temporary):
        assert temporary.name.startswith(".table.partial-") and not temporary.exists()
        with open(temporary, "w") as handle:
            json.dump([1, 2], handle)

    assert json.loads(write_file(tmp_path / "table.json", write).read_text()) == [1, 2]
    assert names_in(tmp_path) == ["table.json"]



# --- targets that are not regular files: links, devices, FIFOs -------------------------------

def device_node(path, minor: int):
    """A character device node in a temporary folder (1, 3 is what /dev/null is; 1, 7 /dev/full);
    skips where this user may not make one."""
    try:
        os.mknod(path, 0o666 | stat.S_IFCHR, os.makedev(1, minor))
    except PermissionError:
        pytest.skip("making a device node needs root")
    return path


def test_a_link_is_followed_and_stays_a_link(tmp_path):
    real = tmp_path / "real.json"
    real.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(real.name)
    chain = tmp_path / "chain.json"  # a link to a link
    chain.symlink_to(link.name)
    write_json(chain, {"new": 1})
    assert link.is_symlink() and chain.is_symlink()
    assert json.loads(real.read_text()) == {"new": 1}
    assert names_in(tmp_path) == ["chain.json", "link.json", "real.json"]  # no temporary left
    dangling = tmp_path / "dangling.json"
    dangling.symlink_to("sub/made.json")
    write_text(dangling, "made")
    assert dangling.is_symlink() and (tmp_path / "sub" / "made.json").read_text() == "made"
    loop = tmp_path / "loop.json"
    loop.symlink_to("loop.json")
    with pytest.raises(OutputFileError, match="loop.json: its symbolic links form a loop"):
        write_text(loop, "x")


def test_a_device_is_written_directly_and_stays_a_device(tmp_path):
    null = device_node(tmp_path / "null", 3)
    write_json(null, {"gone": True})
    assert stat.S_ISCHR(os.stat(null).st_mode) and names_in(tmp_path) == ["null"]
    full = device_node(tmp_path / "full", 7)
    with pytest.raises(OutputFileError, match="cannot write .*full: No space left on device"):
        write_json(full, {"a": 1})
    assert stat.S_ISCHR(os.stat(full).st_mode)
    link = tmp_path / "to-null"  # a link to a device: followed, then written directly
    link.symlink_to(null)
    write_text(link, "x")
    assert link.is_symlink() and stat.S_ISCHR(os.stat(null).st_mode)


def test_a_fifo_is_written_directly_to_its_reader(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    reader = subprocess.Popen(["cat", str(fifo)], stdout=subprocess.PIPE)
    write_json(fifo, {"through": "the pipe"})
    out, _ = reader.communicate(timeout=30)
    assert json.loads(out) == {"through": "the pipe"}
    assert stat.S_ISFIFO(os.stat(fifo).st_mode) and names_in(tmp_path) == ["pipe"]


def test_a_folder_behind_a_link_is_refused_by_name(tmp_path):
    (tmp_path / "folder").mkdir()
    (tmp_path / "link").symlink_to("folder")
    with pytest.raises(OutputFileError, match="link: it is a folder"):
        write_text(tmp_path / "link", "x")


def test_a_command_writes_through_a_fifo_and_a_device(tmp_path):
    """`lrstereo stats --out` on a named pipe prints through it; on a full device it is one
    line and the device stays."""
    from pipeline.datasets.synthetic import SynthConfig, render_dataset

    root = tmp_path / "synth"
    render_dataset(root, SynthConfig(num_images=1, seed=1, height=48, width=128, focal=150.0,
                                     baseline=2.6), progress=False)
    fifo = tmp_path / "stats.pipe"
    os.mkfifo(fifo)
    reader = subprocess.Popen(["cat", str(fifo)], stdout=subprocess.PIPE)
    command = [sys.executable, "-m", "pipeline.cli", "stats", "--root", str(root), "--out"]
    done = subprocess.run([*command, str(fifo)], capture_output=True, text=True, check=False,
                          timeout=300)
    out, _ = reader.communicate(timeout=30)
    assert done.returncode == 0, done.stderr
    assert json.loads(out)["images"] == 1 and stat.S_ISFIFO(os.stat(fifo).st_mode)
    # --out /dev/stdout | jq .: standard output holds the JSON alone, the summary goes to stderr
    stdout = tmp_path / "stdout"  # what /dev/stdout is, made here: a regression replaces only it
    stdout.symlink_to("/proc/self/fd/1")
    done = subprocess.run([*command, str(stdout)], capture_output=True, text=True, check=False,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["images"] == 1 and "valid pixels" in done.stderr
    full = device_node(tmp_path / "full", 7)
    done = subprocess.run([*command, str(full)], capture_output=True, text=True, check=False,
                          timeout=300)
    assert done.returncode != 0 and "Traceback" not in done.stderr
    assert "No space left on device" in done.stderr and stat.S_ISCHR(os.stat(full).st_mode)


def test_standard_output_is_written_through_into_a_pipe_and_into_a_file(tmp_path):
    """`--out /dev/stdout | jq .` and `--out /dev/stdout > file`: the JSON arrives, the node
    stays (a link to the process's descriptor, not a path to rename over)."""
    script = ("import sys; from pipeline.output_files import write_json; "
              "write_json(sys.argv[1], {'out': 1})")
    stdout = tmp_path / "stdout"  # what /dev/stdout is, made here: a regression replaces only it
    stdout.symlink_to("/proc/self/fd/1")
    piped = subprocess.run([sys.executable, "-c", script, str(stdout)], capture_output=True,
                           text=True, check=True)
    assert json.loads(piped.stdout) == {"out": 1}
    into = tmp_path / "into.json"
    with open(into, "w") as handle:
        subprocess.run([sys.executable, "-c", script, str(stdout)], stdout=handle, check=True)
    assert json.loads(into.read_text()) == {"out": 1}
    assert names_in(tmp_path) == ["into.json", "stdout"] and stdout.is_symlink()
