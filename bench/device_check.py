"""Device check: one script that measures what needs a GPU, on a machine with one CUDA GPU.

Whoever first has such a machine runs it once (under 8 minutes) and records the figures:

    bash bench/device_check.sh              # = .venv/bin/python bench/device_check.py
    .venv/bin/python bench/device_check.py --cpu-smoke --output /tmp/x.json   # 1-2 min, no GPU

Sections, in order; each catches its own failure and records it (status ok / partial / failed /
skipped), prints as it goes, and the JSON (default bench/results/device_check.json) is
rewritten after every section, so a failure or a timeout loses nothing already measured:

1. amp: paper-config training steps (256x512, maxdisp 192, width 32, 3 hourglasses, the
   project's loss `disp+fgbg`, Adam, a GradScaler for fp16) in fp32 and under torch.autocast
   fp16 and bf16 (where supported) at batch 4 and 12: it/s, samples/s, max_memory_allocated.
   Deterministic kernels as the trainer sets them (pipeline.runtime.use_deterministic_algorithms),
   plus one case with cudnn.benchmark on and no determinism, to show what that costs.
2. vs_original: the original PSMNet code against ours, as bench/bench_vs_original.py (same
   weights, same inputs, steps alternating in one process; peak memory in fresh processes).
3. ddp: (a) exactly `torchrun --standalone --nproc_per_node 1 tests/engine_train_helper.py DATA
   WORK`, its exit code and time; with one process WORLD_SIZE is 1, so the trainer joins no
   process group and the helper's tiny config trains on the CPU: (a) checks the launch only.
   (b) therefore also `torchrun --nproc_per_node 1 bench/device_check.py --ddp-worker`: the
   project's trainer on the GPU with AMP (single process), then an NCCL process group, a
   DistributedDataParallel model, two steps and an all_reduce.
4. masks: the masks stage's detector, R50-FPN Mask R-CNN (COCO weights when they are in torch's
   checkpoint cache, random otherwise, then at score threshold 0: 100 detections per image,
   the worst case for the mask head), through pipeline.masks.mask_cache_writer.write_mask_cache over
   KITTI-size rendered images, batch size of params.yaml's masks section: images/s.
5. parity: one trained tiny model (trained here on the CPU for a few steps, or --checkpoint),
   predict_full_image on the CPU and on CUDA (default TF32 settings, and TF32 off): the largest
   and mean |difference| in px.

--cpu-smoke runs every section on the CPU at tiny sizes; what is CUDA-only there (NCCL: gloo
instead; the CUDA side of the parity: the CPU at 2 threads against 1) is said in the JSON; it
runs torch at 1 thread.
tests/test_device_check.py runs it. The GPU path has not been run yet (no GPU so far).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
import warnings
from dataclasses import dataclass, replace
from datetime import datetime, timezone
from pathlib import Path

import torch
from bench_common import (
    ORIGINAL_CODE,
    PROJECT,
    TINY_LOSS,
    TINY_MODEL,
    TINY_TRAIN,
    StepCase,
    VsCase,
    build_model,
    command_line,
    machine_description,
    machine_label,
    measure_case,
    memory_of_both,
    random_batch,
    read_params,
    synchronize,
    write_report,
)

DEFAULT_OUTPUT = PROJECT / "bench" / "results" / "device_check.json"
HELPER = PROJECT / "tests" / "engine_train_helper.py"
SECTIONS = ("amp", "vs_original", "ddp", "masks", "parity")


@dataclass(frozen=True)
class Sizes:
    """What each section runs at: the GPU settings, or tiny ones for --cpu-smoke."""

    amp_width: int = 32
    amp_hourglasses: int = 3
    amp_maxdisp: int = 192
    amp_crop: tuple[int, int] = (256, 512)
    amp_batches: tuple[int, ...] = (4, 12)
    amp_warmup: int = 2
    amp_steps: int = 5
    vs_size: tuple[int, int] = (256, 512)
    vs_maxdisp: int = 192
    vs_batches: tuple[int, ...] = (1, 2)
    vs_repeats: int = 5
    vs_memory_steps: int = 2
    ddp_images: int = 4
    mask_images: int = 8
    mask_size: tuple[int, int] = (375, 1242)
    parity_train_images: int = 8
    parity_epochs: int = 3
    parity_size: tuple[int, int] = (375, 1242)
    subprocess_timeout_s: int = 240


# The smoke's AMP net is tiny: fp16 autocast on the CPU runs slow kernels (15-30x fp32). Its
# maxdisp is 64, not 32: at 32 the deepest hourglass volume has depth 2, a Conv3d whose bf16
# weight gradient oneDNN gets wrong on AMD EPYCs with avx512_bf16 (pipeline/precision_check.py;
# it gave the smoke a NaN loss now and then). Its original-vs-ours case is the smallest the
# original takes (256 x 256; batch 2, as a batch of 1 leaves one value per channel for the
# SPP's BatchNorm), and its memory processes only build
# the model (4 steps of the two networks there already take ~25 s on one core).
SMOKE = Sizes(amp_width=8, amp_hourglasses=1, amp_maxdisp=64, amp_crop=(32, 64),
              amp_batches=(2,), amp_warmup=1, amp_steps=1,
              vs_size=(256, 256), vs_maxdisp=16, vs_batches=(2,), vs_repeats=1,
              vs_memory_steps=0, mask_images=2, mask_size=(64, 160), parity_train_images=4,
              parity_epochs=1, parity_size=(64, 160), subprocess_timeout_s=120)


def log(message: str) -> None:
    print(message, flush=True)


def gpu_info(device: torch.device) -> dict:
    if device.type != "cuda":
        return {}
    properties = torch.cuda.get_device_properties(device)
    info = {
        "gpu": torch.cuda.get_device_name(device),
        "gpu_memory_gb": properties.total_memory / 2**30,
        "compute_capability": f"{properties.major}.{properties.minor}",
        "cuda_runtime": torch.version.cuda,
        "cudnn": torch.backends.cudnn.version(),
        "bf16_supported": torch.cuda.is_bf16_supported(),
    }
    with contextlib.suppress(Exception):  # a tuple in recent torch, an int in older ones
        version = torch.cuda.nccl.version()
        info["nccl"] = ".".join(map(str, version)) if isinstance(version, tuple) else str(version)
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        query = subprocess.run(
            ["nvidia-smi", "--query-gpu=name,driver_version,memory.total,clocks.max.sm",
             "--format=csv,noheader"], capture_output=True, text=True, timeout=30, check=False)
        info["nvidia_smi"] = query.stdout.strip()
    return info


def free_cuda() -> None:
    if torch.cuda.is_available():
        torch.cuda.synchronize()
        torch.cuda.empty_cache()


def set_determinism(deterministic: bool) -> None:
    """As the trainer sets it (True), or torch's defaults with cudnn.benchmark on (False)."""
    from pipeline.runtime import use_deterministic_algorithms

    if deterministic:
        use_deterministic_algorithms()
    else:
        torch.use_deterministic_algorithms(False)
        torch.backends.cudnn.deterministic = False
        torch.backends.cudnn.benchmark = True


def restore_torch_defaults() -> None:
    torch.use_deterministic_algorithms(False)
    torch.backends.cudnn.deterministic = False
    torch.backends.cudnn.benchmark = False


def render(root: Path, images: int, size: tuple[int, int], seed: int, **options) -> Path:
    from pipeline.datasets.synthetic import SynthConfig, render_dataset

    if not root.exists():
        config = SynthConfig(num_images=images, seed=seed, height=size[0], width=size[1],
                             **options)
        render_dataset(root, config, progress=False, workers=min(8, os.cpu_count() or 1))
    return root


def tail(text: str, characters: int = 2000) -> str:
    return text[-characters:]


# --- 1. AMP training steps ------------------------------------------------------------------

PRECISIONS = {"fp32": torch.float32, "fp16": torch.float16, "bf16": torch.bfloat16}


def amp_step(model, case: StepCase, device: torch.device, precision: str):
    """One training step as the trainer takes it: autocast forward, float32 loss, scaled
    backward (fp16), Adam. Returns (loss, the GradScaler's scale)."""
    from pipeline.losses import LossConfig, stereo_loss

    dtype = PRECISIONS[precision]
    loss_config = LossConfig(variant=case.loss_variant, maxdisp=case.maxdisp)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3, betas=(0.9, 0.999))
    scaler = torch.amp.GradScaler(device.type, enabled=precision == "fp16")

    def step(batch: dict):
        optimizer.zero_grad(set_to_none=True)
        with torch.autocast(device_type=device.type, dtype=dtype, enabled=precision != "fp32"):
            outputs = model(batch["left"], batch["right"])
        outputs = tuple(output.float() for output in outputs)
        total, _ = stereo_loss(outputs, batch, loss_config)
        scaler.scale(total).backward()
        scaler.step(optimizer)
        scaler.update()
        return float(total.detach()), float(scaler.get_scale()) if scaler.is_enabled() else 1.0

    return step


def amp_case(sizes: Sizes, batch: int, precision: str) -> StepCase:
    return StepCase(name=f"paper b{batch} {precision}", width=sizes.amp_width,
                    num_hourglasses=sizes.amp_hourglasses, maxdisp=sizes.amp_maxdisp,
                    crop=sizes.amp_crop, batch=batch, precision=precision)


def measure_amp_case(sizes: Sizes, device: torch.device, batch: int, precision: str,
                     deterministic: bool) -> dict:
    case = amp_case(sizes, batch, precision)
    result = {"batch": batch, "precision": precision, "deterministic": deterministic,
              "crop": list(case.crop), "maxdisp": case.maxdisp, "width": case.width,
              "num_hourglasses": case.num_hourglasses}
    set_determinism(deterministic)
    free_cuda()
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    model = build_model(case, device)
    data = random_batch(case, device)
    step = amp_step(model, case, device, precision)
    try:
        for _ in range(sizes.amp_warmup):
            step(data)
        seconds, losses = [], []
        for _ in range(sizes.amp_steps):
            synchronize(device)
            start = time.perf_counter()
            loss, scale = step(data)
            synchronize(device)
            seconds.append(time.perf_counter() - start)
            losses.append(loss)
        median = statistics.median(seconds)
        result.update(median_s=median, all_s=seconds, it_per_s=1 / median,
                      samples_per_s=batch / median, losses=losses, grad_scale=scale,
                      loss_finite=all(math.isfinite(value) for value in losses))
        if device.type == "cuda":
            result["max_memory_allocated_mb"] = torch.cuda.max_memory_allocated(device) / 2**20
            result["max_memory_reserved_mb"] = torch.cuda.max_memory_reserved(device) / 2**20
    finally:
        del model, data, step
        free_cuda()
    return result


def bf16_kernel_failures(sizes: Sizes, device: torch.device) -> list[str]:
    """The CPU's bf16 check that a training runs first (pipeline.precision_check), over the
    AMP case's convolutions: each failing call and why. Empty where all pass."""
    from pipeline.precision_check import failing_cases, kernel_cases

    case = amp_case(sizes, min(sizes.amp_batches), "bf16")
    model, batch = build_model(case, device), random_batch(case, device)
    calls = kernel_cases(lambda: model(batch["left"], batch["right"]))
    return [f"{call.describe()}: {why}" for call, why in failing_cases(calls)]


def section_amp(sizes: Sizes, device: torch.device, args) -> dict:
    precisions = ["fp32", "fp16"]
    bf16 = device.type != "cuda" or torch.cuda.is_bf16_supported()
    if bf16:
        precisions.append("bf16")
    # on the CPU a bf16 NaN may be a faulty kernel rather than the code: the report says which
    failures = bf16_kernel_failures(sizes, device) if bf16 and device.type == "cpu" else None
    plan = [(batch, precision, True) for batch in sizes.amp_batches for precision in precisions]
    plan.append((max(sizes.amp_batches), "fp16", False))  # cudnn.benchmark, no determinism
    cases, errors = [], 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # warn_only determinism notes, one per kernel
        try:
            for batch, precision, deterministic in plan:
                label = f"b{batch} {precision}" + ("" if deterministic else " cudnn.benchmark")
                try:
                    result = measure_amp_case(sizes, device, batch, precision, deterministic)
                except Exception as error:  # noqa: BLE001 - an OOM is a result to record
                    errors += 1
                    result = {"batch": batch, "precision": precision,
                              "deterministic": deterministic,
                              "error": f"{type(error).__name__}: {error}"[:2000]}
                    free_cuda()
                    log(f"  {label}: {result['error'][:300]}")
                else:
                    memory = result.get("max_memory_allocated_mb")
                    log(f"  {label}: {result['it_per_s']:.2f} it/s, "
                        f"{result['samples_per_s']:.2f} samples/s"
                        + (f", max allocated {memory:.0f} MB" if memory is not None else ""))
                cases.append(result)
        finally:
            restore_torch_defaults()
    return {"status": "partial" if errors else "ok", "bf16_supported": bf16,
            "bf16_kernel_failures": failures, "loss": "disp+fgbg", "cases": cases}


# --- 2. the original against ours -----------------------------------------------------------

def section_vs_original(sizes: Sizes, device: torch.device, args) -> dict:
    if not (args.original_code / "models" / "stackhourglass.py").is_file():
        return {"status": "skipped", "reason": f"the original code is not at {args.original_code}"}
    cuda_method = torch.Tensor.cuda  # import_original patches it on the CPU; undone below
    cases, errors = [], 0
    try:
        for batch in sizes.vs_batches:
            case = VsCase(*sizes.vs_size, sizes.vs_maxdisp, batch)
            log(f"  {case.name}:")
            try:
                memory = memory_of_both(case, str(device), args.original_code, args.threads,
                                        sizes.vs_memory_steps, log=log)
                free_cuda()
                result = measure_case(case, sizes.vs_repeats, device, args.original_code,
                                      log=log)
                result["peak_memory"] = memory
                if any("error" in value for value in memory.values()):
                    errors += 1
                log(f"  median original {result['median_s']['original']:.3f} s, ours "
                    f"{result['median_s']['ours']:.3f} s, original/ours "
                    f"{result['ratio_original_over_ours']:.2f}; first-step final map differs "
                    f"by {result['first_step']['final_map_max_abs_difference_px']:.2e} px")
            except Exception as error:  # noqa: BLE001
                errors += 1
                result = {"name": case.name, "error": f"{type(error).__name__}: {error}"[:2000]}
                log(f"  {result['error'][:300]}")
            cases.append(result)
            free_cuda()
    finally:
        torch.Tensor.cuda = cuda_method
    return {"status": "partial" if errors else "ok", "original_code": str(args.original_code),
            "cases": cases}


# --- 3. torchrun / DDP ----------------------------------------------------------------------

def torchrun_command() -> list[str]:
    torchrun = Path(sys.executable).with_name("torchrun")
    if torchrun.is_file():
        return [str(torchrun)]
    return [sys.executable, "-m", "torch.distributed.run"]


def run_command(command: list[str], timeout: int, env: dict | None = None) -> dict:
    start = time.perf_counter()
    try:
        completed = subprocess.run(command, capture_output=True, text=True, timeout=timeout,
                                   env=env, cwd=PROJECT, check=False)
        result = {"returncode": completed.returncode, "stdout_tail": tail(completed.stdout),
                  "stderr_tail": tail(completed.stderr)}
    except subprocess.TimeoutExpired as error:
        result = {"returncode": None, "error": f"timed out after {timeout} s",
                  "stderr_tail": tail(error.stderr.decode() if isinstance(error.stderr, bytes)
                                      else error.stderr or "")}
    result["seconds"] = time.perf_counter() - start
    result["command"] = " ".join(command)
    return result


def section_ddp(sizes: Sizes, device: torch.device, args) -> dict:
    data = render(args.work / "ddp-data", sizes.ddp_images, (48, 128), seed=2)
    environment = {**os.environ, "OMP_NUM_THREADS": "1"}
    # (a) the launch as asked for, unchanged
    helper_work = args.work / "ddp-helper"
    helper_summary = args.work / "ddp-helper-summary.json"
    helper = run_command([*torchrun_command(), "--standalone", "--nproc_per_node", "1",
                          str(HELPER), str(data), str(helper_work),
                          "--summary-json", str(helper_summary)],
                         sizes.subprocess_timeout_s, environment)
    helper["exit_0"] = helper["returncode"] == 0
    if helper["exit_0"]:
        summary = json.loads(helper_summary.read_text())
        helper["train_summary"] = {key: summary.get(key) for key in
                                   ("world_size", "device", "steps", "final_loss")}
    helper["note"] = ("WORLD_SIZE=1: the trainer joins no process group (NCCL unused) and the "
                      "helper's tiny config trains on the CPU; this checks the torchrun launch")
    log(f"  (a) helper under torchrun: exit {helper['returncode']}, {helper['seconds']:.1f} s")

    # (b) NCCL (gloo on the CPU) and DDP on this device, and the trainer on it
    backend = "nccl" if device.type == "cuda" else "gloo"
    worker_json = args.work / "ddp-worker.json"
    worker = run_command([*torchrun_command(), "--standalone", "--nproc_per_node", "1",
                          str(Path(__file__).resolve()), "--ddp-worker",
                          "--ddp-device", device.type, "--ddp-backend", backend,
                          "--ddp-data", str(data), "--ddp-work", str(args.work / "ddp-worker"),
                          "--ddp-result", str(worker_json)],
                         sizes.subprocess_timeout_s, environment)
    worker["exit_0"] = worker["returncode"] == 0
    if worker_json.is_file():
        worker["result"] = json.loads(worker_json.read_text())
    log(f"  (b) {backend} worker under torchrun: exit {worker['returncode']}, "
        f"{worker['seconds']:.1f} s" + (f"; {worker['result']}" if "result" in worker else ""))
    ok = helper["exit_0"] and worker["exit_0"] and worker.get("result", {}).get("ok", False)
    result = {"status": "ok" if ok else "failed", "helper": helper, "worker": worker,
              "backend": backend}
    if device.type != "cuda":
        result["cpu_smoke_note"] = "no CUDA: the worker ran gloo on the CPU instead of NCCL"
    return result


def tiny_dataset(data: Path, crop):
    from pipeline.datasets import make_reader
    from pipeline.datasets.training import StereoTrainingDataset

    return StereoTrainingDataset(make_reader("kitti2015", data), crop_size=tuple(crop), seed=3,
                                 use_dataset_foreground=True)


def ddp_worker(args) -> None:
    """Under torchrun: the trainer on --ddp-device, then a process group and DDP steps."""
    import torch.distributed as dist
    from torch.nn.parallel import DistributedDataParallel
    from torch.utils.data import DataLoader

    from pipeline.engine.trainer import train
    from pipeline.engine.training_config import build_model as build_engine_model
    from pipeline.losses import stereo_loss

    result = {"ok": False, "world_size_env": os.environ.get("WORLD_SIZE"),
              "backend": args.ddp_backend}
    try:
        local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        cuda = args.ddp_device == "cuda"
        device = torch.device("cuda", local_rank) if cuda else torch.device("cpu")
        if cuda:
            torch.cuda.set_device(device)
        model_config, train_config, loss_config = TINY_MODEL, TINY_TRAIN, TINY_LOSS
        dataset = tiny_dataset(Path(args.ddp_data), train_config.crop)

        # the project's trainer on this device (fp16 autocast on CUDA); WORLD_SIZE=1: one process
        start = time.perf_counter()
        work = Path(args.ddp_work)
        trained = train(model_config, replace(train_config, device=args.ddp_device,
                                              precision="fp16" if cuda else "fp32",
                                              epochs=1), loss_config, dataset, work / "trainer")
        result["trainer"] = {"seconds": time.perf_counter() - start, "device": trained.device,
                             "steps": trained.steps, "final_loss": trained.final_loss}

        # a process group of this backend, DDP, two steps, an all_reduce of the weights
        start = time.perf_counter()
        dist.init_process_group(args.ddp_backend)
        model = build_engine_model(model_config).to(device).train()
        ddp = DistributedDataParallel(model, device_ids=[local_rank] if cuda else None)
        optimizer = torch.optim.Adam(ddp.parameters(), lr=1e-3)
        loader = DataLoader(dataset, batch_size=2, shuffle=False, num_workers=0)
        losses = []
        for step, batch in enumerate(loader):
            if step == 2:
                break
            batch = {key: value.to(device) for key, value in batch.items()
                     if torch.is_tensor(value)}
            optimizer.zero_grad(set_to_none=True)
            total, _ = stereo_loss(ddp(batch["left"], batch["right"]), batch, loss_config)
            total.backward()  # gradients all-reduced by DDP here
            optimizer.step()
            losses.append(float(total.detach()))
        flat = torch.cat([p.detach().flatten() for p in model.parameters()])
        reduced = flat.clone()
        dist.all_reduce(reduced)
        dist.barrier()
        world_size = dist.get_world_size()
        result["ddp"] = {"seconds": time.perf_counter() - start, "world_size": world_size,
                         "device": str(device), "losses": losses,
                         "all_reduce_max_abs_difference": float(
                             (reduced / world_size - flat).abs().max())}
        dist.destroy_process_group()
        result["ok"] = (all(math.isfinite(value) for value in losses) and len(losses) == 2
                        and result["ddp"]["all_reduce_max_abs_difference"] == 0.0)
    except Exception as error:  # noqa: BLE001 - reported to the parent
        result["error"] = f"{type(error).__name__}: {error}"
        result["traceback"] = tail(traceback.format_exc(), 4000)
    write_report(Path(args.ddp_result), result, quiet=True)
    sys.exit(0 if result["ok"] else 1)


# --- 4. the masks stage's detector ----------------------------------------------------------

def section_masks(sizes: Sizes, device: torch.device, args) -> dict:
    from pipeline.datasets import make_reader
    from pipeline.io import read_image
    from pipeline.masks.detector import build_detector, coco_weights_path, weights_fingerprint
    from pipeline.masks.label_spaces import COCO_NUM_CLASSES, foreground_labels
    from pipeline.masks.mask_cache_writer import predict_masks, write_mask_cache
    from pipeline.masks.store import MaskStore, cache_attrs

    arch = "resnet50_fpn"
    settings = read_params()["masks"]
    start = time.perf_counter()
    data = render(args.work / "masks-data", sizes.mask_images, sizes.mask_size, seed=0,
                  focal=721.5, baseline=0.54)
    render_seconds = time.perf_counter() - start
    reader = make_reader("kitti2015", data)
    weights_file = coco_weights_path(arch)
    coco = weights_file.is_file()
    # random weights score every class near 1/91, below the stage's threshold: threshold 0
    # keeps the detector's cap of 100 detections, the mask head's worst case
    score = float(settings["score_threshold"]) if coco else 0.0
    height, width = sizes.mask_size
    detector = build_detector(arch, COCO_NUM_CLASSES, weights="coco" if coco else None,
                              min_size=min(height, width), max_size=max(height, width),
                              box_score_thresh=score)
    labels = foreground_labels(settings["classes"], "coco")
    attrs = cache_attrs(arch, weights_fingerprint(weights_file if coco else detector), score,
                        settings["mask_threshold"], settings["classes"], "coco")
    detector.to(device)
    warm = [read_image(reader.left_path(reader.ids[0]))]
    predict_masks(detector, warm, device, score, settings["mask_threshold"], labels)  # warm-up
    synchronize(device)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    out = args.work / "masks" / "kitti.h5"
    start = time.perf_counter()
    written = write_mask_cache(detector, reader, out, attrs, batch_size=settings["batch_size"],
                               device=device, score_threshold=score,
                               mask_threshold=settings["mask_threshold"],
                               foreground_labels=labels, progress=False)
    synchronize(device)
    seconds = time.perf_counter() - start
    store = MaskStore(written)
    kept = [len(store.entry(image_id).scores) for image_id in reader.ids]
    result = {
        "status": "ok" if written is not None and len(store) == len(reader) else "failed",
        "arch": arch, "weights": str(weights_file) if coco else "random (COCO file absent)",
        "score_threshold": score, "images": len(reader), "image_size": list(sizes.mask_size),
        "batch_size": settings["batch_size"], "seconds": seconds,
        "images_per_s": len(reader) / seconds, "render_seconds": render_seconds,
        "kept_vehicle_detections_per_image": statistics.mean(kept),
    }
    if device.type == "cuda":
        result["max_memory_allocated_mb"] = torch.cuda.max_memory_allocated(device) / 2**20
    log(f"  {result['images']} images of {height}x{width}: {result['images_per_s']:.2f} images/s"
        f" ({result['weights']}, score threshold {score}, batch {settings['batch_size']})")
    del detector
    free_cuda()
    return result


# --- 5. CPU against CUDA --------------------------------------------------------------------

@contextlib.contextmanager
def tf32(enabled: bool):
    before = torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = enabled
    try:
        yield
    finally:
        torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = before


@contextlib.contextmanager
def cpu_threads(count: int):
    before = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def section_parity(sizes: Sizes, device: torch.device, args) -> dict:
    from pipeline.datasets import make_reader
    from pipeline.datasets.training import StereoTrainingDataset
    from pipeline.engine.stereo_prediction import load_model
    from pipeline.engine.trainer import train
    from pipeline.models import predict_full_image

    result = {}
    if args.checkpoint is not None:
        checkpoint = args.checkpoint
        result["trained"] = f"given: {checkpoint}"
    else:
        model_config, train_config, loss_config = TINY_MODEL, TINY_TRAIN, TINY_LOSS
        data = render(args.work / "parity-train", sizes.parity_train_images, (128, 416), seed=5)
        config = replace(train_config, device="cpu", epochs=sizes.parity_epochs, milestones=())
        start = time.perf_counter()
        with open(os.devnull, "w") as quiet, contextlib.redirect_stderr(quiet):  # tqdm's bar
            trained = train(model_config, config, loss_config,
                            tiny_dataset(data, config.crop), args.work / "parity-work")
        checkpoint = trained.model_path
        result["trained"] = (f"tiny model ({model_config}), {config.epochs} epochs on "
                             f"{sizes.parity_train_images} images on the CPU, "
                             f"{time.perf_counter() - start:.1f} s")
    images = render(args.work / "parity-images", 1, sizes.parity_size, seed=9,
                    focal=721.5, baseline=0.54)
    item = StereoTrainingDataset(make_reader("kitti2015", images), train=False)[0]
    left, right = item["left"][None], item["right"][None]
    model, model_config = load_model(checkpoint, "cpu")
    reference = predict_full_image(model, left, right)[0]

    comparisons = {}
    if device.type == "cuda":
        model_cuda, _ = load_model(checkpoint, device)
        for name, enabled in (("cuda_default_tf32", None), ("cuda_tf32_off", False)):
            with tf32(enabled) if enabled is not None else contextlib.nullcontext():
                settings = {"matmul_allow_tf32": torch.backends.cuda.matmul.allow_tf32,
                            "cudnn_allow_tf32": torch.backends.cudnn.allow_tf32}
                other = predict_full_image(model_cuda, left.to(device), right.to(device))[0]
            comparisons[name] = {**settings, "prediction": other.cpu()}
        result["compared"] = "CPU float32 against CUDA float32"
    else:
        with cpu_threads(2):
            other = predict_full_image(model, left, right)[0]
        comparisons["cpu_2_threads"] = {"prediction": other}
        result["compared"] = (f"no CUDA (--cpu-smoke): the CPU at {torch.get_num_threads()} "
                              "thread(s) against the CPU at 2 threads")
    for name, entry in comparisons.items():
        difference = (entry.pop("prediction") - reference).abs()
        entry.update(max_abs_difference_px=float(difference.max()),
                     mean_abs_difference_px=float(difference.mean()),
                     pixels_over_0_01_px=int((difference > 0.01).sum()))
        log(f"  {name}: max |difference| {entry['max_abs_difference_px']:.3e} px, mean "
            f"{entry['mean_abs_difference_px']:.3e} px")
    result.update(status="ok", image_size=list(reference.shape), maxdisp=model_config.maxdisp,
                  disparity_range_px=[float(reference.min()), float(reference.max())],
                  comparisons=comparisons)
    return result


# --- main -----------------------------------------------------------------------------------

RUNNERS = {"amp": section_amp, "vs_original": section_vs_original, "ddp": section_ddp,
           "masks": section_masks, "parity": section_parity}


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cpu-smoke", action="store_true",
                        help="every section on the CPU at tiny sizes (seconds; figures meaningless)")
    parser.add_argument("--output", type=Path, default=None,
                        help=f"JSON report (default {DEFAULT_OUTPUT.relative_to(PROJECT)}; "
                             "--cpu-smoke: a file in the temp folder)")
    parser.add_argument("--only", nargs="+", choices=SECTIONS, default=list(SECTIONS))
    parser.add_argument("--checkpoint", type=Path, default=None,
                        help="a trained model.pt for the parity section (default: train one)")
    parser.add_argument("--original-code", type=Path, default=ORIGINAL_CODE)
    parser.add_argument("--budget-s", type=float, default=450.0,
                        help="sections not started by then are skipped (default 7.5 min)")
    parser.add_argument("--work", type=Path, default=None,
                        help="scratch folder (default: a temp folder, removed at the end)")
    # the torchrun worker of the ddp section
    parser.add_argument("--ddp-worker", action="store_true", help=argparse.SUPPRESS)
    for name in ("--ddp-device", "--ddp-backend", "--ddp-data", "--ddp-work", "--ddp-result"):
        parser.add_argument(name, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.output is None:
        args.output = (Path(tempfile.gettempdir()) / "device_check_cpu_smoke.json"
                    if args.cpu_smoke else DEFAULT_OUTPUT)
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.ddp_worker:
        ddp_worker(args)
        return 0
    if not args.cpu_smoke and not torch.cuda.is_available():
        log("no CUDA GPU is visible: this check is for a GPU machine (--cpu-smoke runs it on "
            "the CPU at tiny sizes)")
        return 2
    device = torch.device("cpu") if args.cpu_smoke else torch.device("cuda", 0)
    sizes = SMOKE if args.cpu_smoke else Sizes()
    # --cpu-smoke: 1 thread (0: torch's default). Tiny sizes gain nothing from more, and on a
    # shared 2-core machine 2 threads made tiny steps 20x slower (1.6 s -> 33 s of training).
    args.threads = 1 if args.cpu_smoke else 0
    if args.threads:
        torch.set_num_threads(args.threads)
    started = time.perf_counter()
    keep_work = args.work is not None
    args.work = Path(args.work or tempfile.mkdtemp(prefix="device-check-"))
    args.work.mkdir(parents=True, exist_ok=True)
    report = {
        "machine": {**machine_description(device), **gpu_info(device)},
        "mode": "cpu-smoke" if args.cpu_smoke else "cuda",
        "command": command_line(),
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "sizes": {key: list(value) if isinstance(value, tuple) else value
                  for key, value in sizes.__dict__.items()},
        "sections": {},
    }
    log(f"device check ({report['mode']}) on {machine_label(report['machine'])}")

    def write() -> None:
        report["total_seconds"] = time.perf_counter() - started
        write_report(args.output, report, quiet=True)

    try:
        for name in args.only:
            elapsed = time.perf_counter() - started
            log(f"== {name} (at {elapsed:.0f} s)")
            if elapsed > args.budget_s:
                entry = {"status": "skipped",
                         "reason": f"time budget of {args.budget_s:.0f} s spent"}
            else:
                start = time.perf_counter()
                try:
                    entry = RUNNERS[name](sizes, device, args)
                except Exception as error:  # noqa: BLE001 - one failing section loses no other
                    entry = {"status": "failed", "error": f"{type(error).__name__}: {error}"[:2000],
                             "traceback": tail(traceback.format_exc(), 4000)}
                    free_cuda()
                entry["seconds"] = time.perf_counter() - start
            report["sections"][name] = entry
            log(f"   {name}: {entry['status']}"
                + (f" ({entry['error'][:300]})" if "error" in entry else "")
                + (f" in {entry['seconds']:.1f} s" if "seconds" in entry else ""))
            write()
    finally:
        if not keep_work:
            shutil.rmtree(args.work, ignore_errors=True)
    write()
    statuses = {name: entry["status"] for name, entry in report["sections"].items()}
    log(f"wrote {args.output} ({report['total_seconds']:.0f} s): {statuses}")
    return 0 if all(status == "ok" for status in statuses.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
