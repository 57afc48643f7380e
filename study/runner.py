"""Run a study's experiments through DVC's own queue and export each finished one.

    run_study(project, recipe, planned, jobs)   (`python scripts/studies.py run`)

Each planned run is queued as `dvc exp run --queue -n NAME -S ++key=value ...` (the recipe's
overrides, then the run's own), `dvc queue start -j JOBS` works through the queue in DVC's
temporary workspaces, and each experiment that succeeds is exported from its Git ref into
results/ablation/<recipe>/<NAME>/ (its metrics and logs, EXPORTS) with run.json (the params it
ran with, its wall time, the commit and the machine): commit that folder, as DVC's experiments
live only in this clone.

The stages before training (UPSTREAM_STAGES) are reproduced once in the workspace before the
first run is queued, where some run leaves their params as params.yaml has them: every queued
experiment starts from the workspace's dvc.lock, and DVC restores a stage whose deps and params
match it from the outputs it records, rerunning the stage, without asking the run cache, when
those are not in the cache. A lock written on another CPU may record a detector this CPU's
training does not give bit for bit, and without this step every experiment retrained it. Where
the lock's outputs are in the cache the step is a checkout.

Resumable: a run whose folder holds run.json is not queued again, and one that finished in an
earlier call but was not exported is exported without running. Each run is looked for at the
commit it was queued from (recorded in .dvc/tmp/studies/RECIPE.json), so work may be
committed while a study trains, and the runner stopped and started again meanwhile. Runs that
share a pretraining pretrain once: the training stages have no persistent outputs, so DVC's run
cache gives the second experiment the first one's pretrained model (queue them with -j 1: two
at once would both train it). Plans that depend on finished runs (the decisive study's
lambda) are planned again after each export.

The queue costs about 8 s per experiment more than a loop of `dvc exp run` in the workspace
(bench/README.md section 11): nothing beside a study's minutes of training per run. On two
cores, -j 2 is not faster than -j 1 (two torch processes slow each other more than 2x).
DVC's worker can stop while runs are still queued (treeverse/dvc#10562; here also kombu's file
broker failing it with a JSONDecodeError): where runs wait and none runs for a minute, the call
starts the worker again, and gives up with an error when the queue then starts none either.
To stop: stop this call (Ctrl-C), then `dvc queue stop` (after the running experiment) or
`dvc queue kill NAME`; calling the same command again goes on with what is left.
"""

from __future__ import annotations

import json
import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import yaml

from pipeline.machine import machine_description
from pipeline.output_files import write_json
from pipeline.portable import kernel_pins
from study.layout import ERROR_MAP, EXPORTS, PRETRAINED_EXPORTS, results_folder
from study.recipes import set_flags

# the stages before training, the same in every run of a study whose overrides leave their params
UPSTREAM_STAGES = ("synth", "detector", "masks")
# between looks at DVC's queue: a look (`dvc exp show`) takes about 2 s of CPU from the
# training beside it (25 experiments, 2 cores), and a study's run takes half an hour or more
POLL_SECONDS = 60
SHOW_ATTEMPTS = 5
SHOW_RETRY_SECONDS = 20
# `dvc exp show` takes seconds; now and then it never returns, waiting in pygit2's BlobIO for a
# blob of a running experiment (a lost wakeup in _BlobIO.readinto, pygit2 1.21): stop it, ask again
SHOW_TIMEOUT_S = 120
# how long runs may wait queued with none running before the call starts the worker again: a
# worker takes a few seconds to start, and to start the next run after one
STALL_SECONDS = 60
QUEUED, RUNNING, FAILED, SUCCESS, DONE = "queued", "running", "failed", "success", "done"


class StudyError(RuntimeError):
    """An experiment failed or DVC refused a command: the message says which and how to see why."""


def dvc(project: Path, *args: str, capture: bool = True,
        timeout: float | None = None) -> subprocess.CompletedProcess:
    """Run a DVC command in `project`; one still running after `timeout` seconds is stopped and
    returns status -9."""
    try:
        return subprocess.run(["dvc", *args], cwd=project, check=False, text=True,
                              capture_output=capture, timeout=timeout)
    except subprocess.TimeoutExpired:
        return subprocess.CompletedProcess(["dvc", *args], -9, "",
                                           f"dvc {args[0]} still ran after {timeout:.0f} s")


def git(project: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], cwd=project, check=False, text=True,
                          capture_output=True)


def baselines_file(project: Path, recipe: str) -> Path:
    """Where the runner keeps the commit each of a recipe's runs was queued from: in DVC's tmp
    folder, as the queue itself lives only in this clone."""
    return project / ".dvc" / "tmp" / "studies" / f"{recipe}.json"


def read_baselines(project: Path, recipe: str) -> dict[str, str]:
    """name -> the commit the run was queued from, of the recipe's runs queued in this clone
    and not since removed with their commits; {} before the first."""
    path = baselines_file(project, recipe)
    recorded = json.loads(path.read_text()) if path.is_file() else {}
    present = {rev for rev in set(recorded.values())
               if git(project, "cat-file", "-e", f"{rev}^{{commit}}").returncode == 0}
    return {name: rev for name, rev in recorded.items() if rev in present}


def experiments_state(project: Path, baselines: dict[str, str] | None = None) -> dict[str, dict]:
    """name -> {"state": queued | running | failed | done, "rev": the experiment's commit} of
    the experiments DVC knows in this clone (`dvc exp show --json`): each run named in
    `baselines` (name -> commit) as queued from that commit, any other from HEAD. So a run
    stays found when work is committed while it trains, and another recipe's run of the same
    name from another commit is not taken for it."""
    head = git(project, "rev-parse", "HEAD").stdout.strip()
    baselines = baselines or {}
    revs = sorted({head, *baselines.values()})
    for attempt in range(SHOW_ATTEMPTS):
        shown = dvc(project, "exp", "show", "--json", *(f"--rev={rev}" for rev in revs),
                    timeout=SHOW_TIMEOUT_S)
        if shown.returncode == 0:
            break
        # a worker setting up its temporary workspace makes `dvc exp show` fail for a moment
        time.sleep(SHOW_RETRY_SECONDS)
    else:
        raise StudyError(f"dvc exp show failed: {shown.stderr.strip()}")
    states = {}
    for commit in json.loads(shown.stdout or "[]"):
        for experiment in commit.get("experiments") or []:
            name = experiment.get("name")
            if commit.get("rev") != baselines.get(name, head):
                continue
            executor = experiment.get("executor") or {}
            rev = experiment["revs"][0]["rev"] if experiment.get("revs") else None
            # a finished experiment shows "success" while the queue remembers its task, and no
            # executor after
            state = executor.get("state") or DONE
            states[name] = {"state": DONE if state == SUCCESS else state, "rev": rev,
                            "log": (executor.get("local") or {}).get("log")}
    return states


def start_workers(project: Path, jobs: int) -> None:
    """`dvc queue start -j JOBS`, its words printed here. They pass through a file: DVC's launcher
    leaves a process holding the command's standard output until the worker ends, so a caller
    reading that output through a pipe (as a test or a log collector does) would wait for the
    worker to end rather than for this call."""
    with tempfile.TemporaryFile() as output:
        started = subprocess.run(["dvc", "queue", "start", "-j", str(jobs)], cwd=project,
                                 stdout=output, stderr=subprocess.STDOUT, check=False)
        output.seek(0)
        words = output.read().decode(errors="replace")
    print(words, end="", flush=True)
    if started.returncode != 0:
        raise StudyError(f"dvc queue start failed: {words.strip()}")


def only(planned, names) -> list[tuple[str, dict[str, object]]]:
    """The planned runs called one of `names`; ValueError naming those that are not planned."""
    unknown = sorted(set(names) - {name for name, _ in planned})
    if unknown:
        raise ValueError(" ".join(unknown))
    return [(name, overrides) for name, overrides in planned if name in names]


def is_done(folder: Path, name: str) -> bool:
    return (folder / name / "run.json").is_file()


def read_at(project: Path, rev: str):
    """The project's files as experiment `rev` left them, Git's and DVC's cache's alike."""
    from dvc.api import DVCFileSystem

    return DVCFileSystem(str(project), rev=rev)


def export(project: Path, rev: str, out: Path, error_map: bool, shared_pretraining: bool) -> None:
    """Copy a finished experiment's metrics and logs from its commit `rev` into `out` (its first
    error map where the report shows it), and where the recipe's runs share one pretraining,
    the pretrained model's into pretrained/ the first time."""
    files = read_at(project, rev)
    out.mkdir(parents=True, exist_ok=True)
    for target, source in EXPORTS.items():
        if not files.exists(source):
            raise StudyError(f"experiment {rev[:8]} has no {source}: not a finished run of this "
                             "pipeline")
        (out / target).write_bytes(files.read_bytes(source))
    folder, suffix = ERROR_MAP
    maps = sorted(path for path in files.ls(folder, detail=False) if path.endswith(suffix)) \
        if files.exists(folder) else []
    if error_map and maps:
        name = Path(maps[0]).name.removesuffix(suffix)
        (out / f"error_{name}.png").write_bytes(files.read_bytes(maps[0]))
    pretrained = out.parent / "pretrained"
    if shared_pretraining and not (pretrained / "evaluate.json").is_file():
        pretrained.mkdir(parents=True, exist_ok=True)
        for target, source in PRETRAINED_EXPORTS.items():
            (pretrained / target).write_bytes(files.read_bytes(source))


def run_record(project: Path, name: str, recipe: str, overrides: dict, rev: str,
               seconds: float | None) -> dict:
    """run.json: what the experiment ran (overrides, commit, params), its wall time and where.
    The commit is the experiment's baseline (its commit's parent), which the workspace's HEAD
    may have left while it ran."""
    commit = subprocess.run(["git", "rev-parse", f"{rev}^"], cwd=project, check=True, text=True,
                            capture_output=True).stdout.strip()
    files = read_at(project, rev)
    device = json.loads(files.read_bytes(EXPORTS["finetune.json"]))["device"]
    params = yaml.safe_load(files.read_bytes("params.yaml"))
    # the pins the stages ran with (they pin themselves from the run's params; this process
    # has none of them)
    pins = kernel_pins(params.get("runtime", {}).get("portable", False))
    return {"name": name, "recipe": recipe, "overrides": overrides,
            "seconds": None if seconds is None else round(seconds), "commit": commit,
            "experiment": rev, "params": params,
            "machine": {**machine_description(device), "kernel_pins": pins}}


def queue(project: Path, recipe: str, name: str, overrides: dict) -> None:
    """Queue one experiment, first removing any experiment or queued task of the same name
    (left by an interrupted or failed study: DVC refuses a name twice), and record the commit
    it is queued from (baselines_file)."""
    dvc(project, "queue", "remove", name)
    dvc(project, "exp", "remove", name)
    queued = dvc(project, "exp", "run", "--queue", "-n", name, *set_flags(overrides))
    if queued.returncode != 0:
        raise StudyError(f"dvc exp run --queue -n {name} failed: {queued.stderr.strip()}")
    baselines = read_baselines(project, recipe)
    baselines[name] = git(project, "rev-parse", "HEAD").stdout.strip()
    write_json(baselines_file(project, recipe), baselines)
    print(f"study: queued {name}", flush=True)


def reads(stage_params: dict, params: dict, key: str) -> bool:
    """Whether a stage whose params are `stage_params` (dvc.api.params_show's nesting) reads the
    dotted `key` of params.yaml (`params`). A key params.yaml lacks (set with ++) counts as read
    where the stage reads its section."""
    def has(tree: dict, parts: list[str]) -> bool:
        for part in parts:
            if not isinstance(tree, dict) or part not in tree:
                return False
            tree = tree[part]
        return True

    parts = key.split(".")
    if has(params, parts):
        return has(stage_params, parts)
    return has(stage_params, parts[:-1])


def upstream_stages(project: Path, planned: list[dict]) -> list[str]:
    """The UPSTREAM_STAGES (foreach items by name) that at least one planned run's overrides
    leave as params.yaml has them: those runs restore them from the workspace's dvc.lock."""
    from dvc.api import params_show

    params = yaml.safe_load((project / "params.yaml").read_text()) or {}
    listed = dvc(project, "stage", "list", "--name-only")
    if listed.returncode != 0:
        raise StudyError(f"dvc stage list failed: {listed.stderr.strip()}")
    stages = []
    for name in listed.stdout.split():
        if name.split("@")[0] not in UPSTREAM_STAGES:
            continue
        stage_params = params_show(stages=[name], repo=str(project))
        if any(not any(reads(stage_params, params, key) for key in overrides)
               for overrides in planned):
            stages.append(name)
    return stages


def reproduce_upstream(project: Path, planned: list[dict]) -> None:
    """`dvc repro` the upstream stages the planned runs share, in the workspace (see the
    module's doc: why)."""
    stages = upstream_stages(project, planned)
    if not stages:
        return
    print(f"study: {', '.join(stages)} once in the workspace, so that every queued experiment "
          "restores them", flush=True)
    done = dvc(project, "repro", *stages, capture=False)
    if done.returncode != 0:
        raise StudyError(f"dvc repro {' '.join(stages)} failed (its output above)")
    changed = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", "dvc.lock"], cwd=project,
                             check=False).returncode
    if changed:
        print("study: dvc.lock now records this machine's outputs of them (uncommitted; the "
              "queued experiments start from it)", flush=True)


def commit_time(project: Path, rev: str) -> int:
    """When DVC committed the experiment `rev` (it does so when the experiment has finished)."""
    return int(subprocess.run(["git", "log", "-1", "--format=%ct", rev], cwd=project, check=True,
                              text=True, capture_output=True).stdout.strip())


def run_study(project: Path, recipe: str, plan: Callable[[], list[tuple[str, dict]]],
              jobs: int = 1, shared_pretraining: bool = True,
              pictured: Callable[[str], bool] = lambda name: False,
              poll_seconds: float = POLL_SECONDS,
              restart_after: float = STALL_SECONDS) -> int:
    """Queue the runs `plan()` gives that have not been exported, start `jobs` workers, export
    each as it finishes and plan again, until every planned run is exported; returns how many
    were exported. DVC's queue is looked at every `poll_seconds`; where runs wait `restart_after`
    seconds with none running, the worker is started again, once. StudyError when an
    experiment queued by this call fails (the worker goes on with the rest of the queue),
    leaves DVC's list for `restart_after` seconds, or waits that long again after the
    restart."""
    edited = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", "params.yaml", "dvc.yaml"],
                            cwd=project, check=False).returncode
    if edited:
        raise StudyError("params.yaml or dvc.yaml has uncommitted changes, which every queued "
                         "experiment would carry: commit or stash them first")
    folder = results_folder(project, recipe)
    exported, queued_here, worker, upstream_ready = 0, set(), False, False
    # since when (time.monotonic) the polls have found runs queued and none running, None
    # while one runs; whether the worker was started again and has not started a run since
    stalled_since, restarted = None, False
    # since when each run this call queued has been missing from DVC's list
    missing_since: dict[str, float] = {}
    # wall time of a run: from the previous run's end (or the call's start) to its own, which
    # is the run's own with one worker
    last_end = time.time()
    # runs already running when this call began: their start is not known here, so no wall time
    running_before = {name for name, state in
                      experiments_state(project, read_baselines(project, recipe)).items()
                      if state.get("state") == RUNNING}
    while True:
        planned = {name: overrides for name, overrides in plan() if not is_done(folder, name)}
        if not planned:
            return exported
        states = experiments_state(project, read_baselines(project, recipe))
        waiting = False
        for name, overrides in planned.items():
            state = states.get(name, {})
            if state.get("state") == DONE:
                end = commit_time(project, state["rev"])
                timed = name in queued_here and name not in running_before and end > last_end
                seconds = end - last_end if timed else None
                last_end = max(last_end, end)
                export(project, state["rev"], folder / name, pictured(name), shared_pretraining)
                record = run_record(project, name, recipe, overrides, state["rev"], seconds)
                (folder / name / "run.json").write_text(json.dumps(record, indent=2) + "\n")
                print(f"study: {name} done, metrics in {(folder / name).relative_to(project)}",
                      flush=True)
                exported += 1
            elif state.get("state") == FAILED and name in queued_here:
                log = f" ({state['log']})" if state.get("log") else ""
                raise StudyError(f"experiment {name} failed: see `dvc queue logs {name}`{log}; "
                                 "fix it and run the same command again")
            elif state.get("state") in (QUEUED, RUNNING):
                queued_here.add(name)  # queued by an earlier call, or by this one: wait for it
                missing_since.pop(name, None)
                waiting = True
            elif name in queued_here:
                # queued here but in no state DVC shows: a worker setting up its workspace hides
                # it for a moment; a task lost by the queue's broker hides it for good
                missing_since.setdefault(name, time.monotonic())
                if time.monotonic() - missing_since[name] > restart_after:
                    raise StudyError(f"experiment {name} left DVC's queue without finishing or "
                                     "failing: see `dvc queue status`; run the same command "
                                     "again to queue it again")
                waiting = True
            else:
                if not upstream_ready:
                    reproduce_upstream(project, list(planned.values()))
                    upstream_ready = True
                queue(project, recipe, name, overrides)
                queued_here.add(name)
                waiting = True
        if waiting:
            if not worker:
                start_workers(project, jobs)
                worker = True
            elif any(states.get(name, {}).get("state") == RUNNING for name in planned):
                stalled_since, restarted = None, False
            else:
                # runs wait and none runs: the worker is gone, or alive and taking nothing
                stalled_since = stalled_since or time.monotonic()
            if stalled_since is not None and time.monotonic() - stalled_since >= restart_after:
                if restarted:
                    raise StudyError(f"DVC's queue started no run in {restart_after:.0f} s, "
                                     "after its worker was started again too: see "
                                     ".dvc/tmp/exps/celery/*.out and `dvc queue status`; run "
                                     "the same command again to go on")
                print("study: runs wait in DVC's queue and none runs; starting its worker again",
                      flush=True)
                start_workers(project, jobs)
                stalled_since, restarted = None, True
            time.sleep(poll_seconds)
