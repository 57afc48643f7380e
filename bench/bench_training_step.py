"""Benchmark: PSMNet training step (forward + loss + backward + Adam) and full-image inference.

Sections (`--only` picks some; all by default):

- steps: step time and peak memory of the paper's network (width 32, 3 hourglasses, maxdisp
  192) at the 256x512 crop, batch 1 and 2, and of the default configuration of params.yaml;
  the Python-loop cost volume against the vectorised one; bf16 autocast; channels_last.
- loss: the LR loss's overhead, `disp` against `disp+fgbg`, steps of the two interleaved on one
  model so that a busy machine slows both alike.
- bf16: what bf16 autocast does to the numbers: the EPE between fp32 and bf16 predictions of
  the same trained weights, and the loss after N training steps from one initialisation.
- inference: eval-mode `predict_full_image` of the paper's network at 384x1248.

Each step case runs in a fresh process, so that its peak memory (ru_maxrss on the CPU,
torch.cuda.max_memory_allocated on CUDA) is its own and a crash (channels_last with oneDNN has
crashed here) is recorded instead of ending the benchmark. Every figure is the median of
`--repeats` timed repeats after one warm-up. Results: bench/results/training_step.json.

    .venv/bin/python bench/bench_training_step.py [--repeats 3] [--only steps loss bf16 inference]
    .venv/bin/python bench/bench_training_step.py --tiny   # seconds: a smoke test of every path

What the bench scripts share (the machine record, timing, peak memory, fresh processes, the
step cases, their random batch, model and training step) is in bench/bench_common.py.
"""

from __future__ import annotations

import argparse
import json
import statistics
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch
from bench_common import (
    PROJECT,
    StepCase,
    build_model,
    default_case,
    default_device,
    device_with_threads,
    machine_description,
    machine_label,
    make_training_step,
    median_time,
    paper_case,
    peak_memory_mb,
    print_case,
    random_batch,
    read_params,
    run_in_fresh_process,
    write_report,
)

DEFAULT_OUTPUT = PROJECT / "bench" / "results" / "training_step.json"


# --- the step cases ------------------------------------------------------------------------

def measure_step_case(case: StepCase, repeats: int, device_name: str, threads: int) -> dict:
    """Time one case (run in a fresh process by the caller)."""
    if threads > 0:
        torch.set_num_threads(threads)
    device = torch.device(device_name)
    if case.cost_volume == "loop":
        # Swap PSMNet's vectorised builder for the original's loop (only inside this process).
        import pipeline.models.psmnet as psmnet_module
        from pipeline.models.cost_volume import build_concat_cost_volume_loop

        psmnet_module.build_concat_cost_volume = build_concat_cost_volume_loop
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    model = build_model(case, device)
    batch = random_batch(case, device)
    step = make_training_step(model, case, device)
    timing = median_time(lambda: step(batch), repeats, device)
    return {**asdict(case), **timing, "peak_memory_mb": peak_memory_mb(device),
            "samples_per_s": case.batch / timing["median_s"]}


def step_cases(args) -> list[StepCase]:
    crop, first = args.paper_crop, args.paper_batches[0]
    cases = [paper_case(crop, batch) for batch in args.paper_batches]
    cases += [
        paper_case(crop, first, cost_volume="loop", name=f"paper b{first} loop cost volume"),
        paper_case(crop, first, precision="bf16", name=f"paper b{first} bf16 autocast"),
        paper_case(crop, first, channels_last=True, name=f"paper b{first} channels_last"),
    ]
    cases += [
        default_case(args.params),
        default_case(args.params, cost_volume="loop", name="default loop cost volume"),
        default_case(args.params, precision="bf16", name="default bf16 autocast"),
    ]
    return cases


def run_steps(args) -> list[dict]:
    results = []
    for case in step_cases(args):
        repeats = args.repeats if case.name.startswith("default") else args.paper_repeats
        result = run_in_fresh_process(measure_step_case, case, repeats, args.device, args.threads)
        result = {**asdict(case), **result}
        results.append(result)
        print_case(f"{case.name:>34}", result, lambda r: (
            f"{r['median_s']:.3f} s/step, {r['samples_per_s']:.2f} samples/s, "
            f"peak {r['peak_memory_mb']:.0f} MB"))
    return results


# --- the LR loss's overhead -----------------------------------------------------------------

def measure_loss_overhead(case: StepCase, repeats: int, device_name: str, threads: int) -> dict:
    """Steps with `disp` and with `disp+fgbg`, interleaved on one model; and the loss alone."""
    from pipeline.losses import LossConfig, stereo_loss

    if threads > 0:
        torch.set_num_threads(threads)
    device = torch.device(device_name)
    model = build_model(case, device)
    batch = random_batch(case, device)
    # One model; only the loss differs between the two steps (each has its own Adam).
    variants = ("disp", "disp+fgbg")
    configs = {variant: replace(case, loss_variant=variant) for variant in variants}
    steps = {variant: make_training_step(model, configs[variant], device) for variant in variants}
    for variant in variants:  # warm-up
        steps[variant](batch)
    seconds = {variant: [] for variant in variants}
    for _ in range(repeats):
        for variant in variants:
            timing = median_time(lambda variant=variant: steps[variant](batch), 1, device,
                                 warmup=0)
            seconds[variant].append(timing["median_s"])

    # The loss by itself (forward and backward of its own graph), on fixed predictions.
    with torch.no_grad():
        outputs = tuple(output.detach() for output in model(batch["left"], batch["right"]))
    loss_alone = {}
    for variant in steps:
        config = LossConfig(variant=variant, maxdisp=case.maxdisp)
        leaves = tuple(output.clone().requires_grad_() for output in outputs)

        def loss_step(config=config, leaves=leaves):
            total, _ = stereo_loss(leaves, batch, config)
            total.backward()

        loss_alone[variant] = median_time(loss_step, repeats, device)["median_s"]

    medians = {variant: statistics.median(values) for variant, values in seconds.items()}
    return {
        **asdict(case),
        "step_median_s": medians,
        "step_all_s": seconds,
        "overhead_percent": 100 * (medians["disp+fgbg"] / medians["disp"] - 1),
        "loss_alone_median_s": loss_alone,
    }


def run_loss(args) -> list[dict]:
    results = []
    cases = [(default_case(args.params), args.loss_repeats),
             (paper_case(args.paper_crop, args.paper_batches[0]), args.paper_repeats)]
    for case, repeats in cases:
        result = run_in_fresh_process(measure_loss_overhead, case, repeats, args.device,
                                      args.threads)
        results.append(result)
        if "error" in result:
            print(f"loss overhead, {case.name}: {result['error']}")
            continue
        print(f"loss overhead, {case.name}: disp {result['step_median_s']['disp']:.3f} s, "
              f"disp+fgbg {result['step_median_s']['disp+fgbg']:.3f} s/step "
              f"({result['overhead_percent']:+.1f} %); the loss alone "
              f"{1000 * result['loss_alone_median_s']['disp']:.1f} / "
              f"{1000 * result['loss_alone_median_s']['disp+fgbg']:.1f} ms")
    return results


# --- bf16 accuracy --------------------------------------------------------------------------

def training_batches(root: Path, masks_path: Path | None, crop, batch_size: int, count: int):
    """`count` batches of real training crops (the trainer's dataset), always the same ones."""
    from torch.utils.data import DataLoader

    from pipeline.datasets import make_reader
    from pipeline.datasets.training import StereoTrainingDataset
    from pipeline.masks.store import MaskStore

    masks = MaskStore(masks_path) if masks_path is not None and masks_path.exists() else None
    dataset = StereoTrainingDataset(make_reader("kitti2015", root), crop_size=tuple(crop),
                                    masks=masks, seed=0)
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=0)
    batches = []
    for batch in loader:
        batches.append({name: value for name, value in batch.items() if name != "image_id"})
        if len(batches) == count:
            break
    return batches


def measure_bf16_accuracy(args_dict: dict) -> dict:
    """fp32 against bf16: predictions of the same trained weights, and N training steps."""
    from pipeline.datasets import make_reader
    from pipeline.datasets.training import StereoTrainingDataset
    from pipeline.engine.stereo_prediction import load_model
    from pipeline.models.inference import predict_full_image

    threads, device = args_dict["threads"], torch.device(args_dict["device"])
    if threads > 0:
        torch.set_num_threads(threads)
    data_root = Path(args_dict["data_root"])
    result = {"data_root": str(data_root)}

    # 1. Predictions of the trained model in fp32 and under bf16 autocast.
    checkpoint = Path(args_dict["checkpoint"])
    if checkpoint.exists():
        model, model_config = load_model(checkpoint, device)
        # The held-out images when the set has the KITTI split's ids (the default benchmark).
        val_split = PROJECT / "data" / "splits" / "kitti2015_val.txt"
        reader = make_reader("kitti2015", data_root)
        if val_split.exists() and len(reader) >= 200:
            reader = make_reader("kitti2015", data_root, split_file=val_split)
        dataset = StereoTrainingDataset(reader, train=False)
        epe_between, epe_to_truth = [], {"fp32": [], "bf16": []}
        for index in range(min(args_dict["accuracy_images"], len(dataset))):
            item = dataset[index]
            left, right = item["left"][None].to(device), item["right"][None].to(device)
            predictions = {"fp32": predict_full_image(model, left, right)[0]}
            with torch.autocast(device_type=device.type, dtype=torch.bfloat16):
                predictions["bf16"] = predict_full_image(model, left, right)[0].float()
            truth = item["disparity"].to(device)
            # ground truth outside (0, maxdisp) is ignored, as in training and evaluation
            valid = item["valid"].to(device) & (truth < model_config.maxdisp)
            epe_between.append(float((predictions["fp32"] - predictions["bf16"]).abs().mean()))
            for precision, prediction in predictions.items():
                error = (prediction - truth).abs()[valid]
                epe_to_truth[precision].append(float(error.mean()))
        result["prediction"] = {
            "checkpoint": str(checkpoint),
            "model_config": {key: getattr(model_config, key)
                             for key in ("maxdisp", "width", "num_hourglasses")},
            "images": len(epe_between),
            "split": str(reader.ids[0]) + " .. " + str(reader.ids[-1]),
            "epe_fp32_vs_bf16_px": float(np.mean(epe_between)),
            "epe_to_ground_truth_px": {k: float(np.mean(v)) for k, v in epe_to_truth.items()},
        }
    else:
        result["prediction"] = {"error": f"{checkpoint} not found: pass --checkpoint"}

    # 2. N training steps from one initialisation on the same real batches, fp32 and bf16.
    case = StepCase(**args_dict["case"])
    batches = training_batches(data_root, Path(args_dict["masks"]), case.crop, case.batch,
                               args_dict["accuracy_steps"])
    batches = [{name: value.to(device) for name, value in batch.items()} for batch in batches]
    losses = {}
    for precision in ("fp32", "bf16"):
        precise_case = replace(case, precision=precision)
        step = make_training_step(build_model(precise_case, device, seed=0), precise_case, device)
        losses[precision] = [step(batch) for batch in batches]
    tail = max(1, len(batches) // 4)
    result["training"] = {
        **asdict(case),
        "steps": len(batches),
        "loss_curve": losses,
        f"mean_loss_last_{tail}": {k: float(np.mean(v[-tail:])) for k, v in losses.items()},
    }
    return result


def run_bf16(args) -> dict:
    args_dict = {
        "threads": args.threads, "device": args.device, "data_root": str(args.data_root),
        "masks": str(args.masks), "checkpoint": str(args.checkpoint),
        "accuracy_images": args.accuracy_images, "accuracy_steps": args.accuracy_steps,
        "case": asdict(default_case(args.params)),
    }
    result = run_in_fresh_process(measure_bf16_accuracy, args_dict)
    prediction, training = result.get("prediction", {}), result.get("training", {})
    if "epe_fp32_vs_bf16_px" in prediction:
        truth = prediction["epe_to_ground_truth_px"]
        print(f"bf16 prediction: EPE fp32 vs bf16 {prediction['epe_fp32_vs_bf16_px']:.3f} px; "
              f"EPE to ground truth fp32 {truth['fp32']:.3f}, bf16 {truth['bf16']:.3f} px "
              f"({prediction['images']} images)")
    if training:
        key = next(k for k in training if k.startswith("mean_loss_last"))
        print(f"bf16 training, {training['steps']} steps: {key} fp32 {training[key]['fp32']:.4f}, "
              f"bf16 {training[key]['bf16']:.4f}")
    return result


# --- inference ------------------------------------------------------------------------------

def measure_inference(size, repeats: int, device_name: str, threads: int, precision: str) -> dict:
    from pipeline.models import PSMNet
    from pipeline.models.inference import predict_full_image

    if threads > 0:
        torch.set_num_threads(threads)
    device = torch.device(device_name)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    torch.manual_seed(0)
    model = PSMNet(maxdisp=192, width=32, num_hourglasses=3).to(device).eval()
    height, width = size
    left = torch.randn(1, 3, height, width, device=device)
    right = torch.randn(1, 3, height, width, device=device)

    def infer():
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16,
                            enabled=precision == "bf16"):
            predict_full_image(model, left, right)

    timing = median_time(infer, repeats, device)
    return {"size": list(size), "precision": precision, **timing,
            "peak_memory_mb": peak_memory_mb(device)}


def run_inference(args) -> list[dict]:
    results = []
    for precision in args.inference_precisions:
        result = run_in_fresh_process(measure_inference, tuple(args.inference_size),
                                      args.paper_repeats, args.device, args.threads, precision)
        results.append(result)
        print_case(f"inference {args.inference_size[0]}x{args.inference_size[1]} {precision}",
                   result, lambda r: (f"{r['median_s']:.2f} s/image, "
                                      f"peak {r['peak_memory_mb']:.0f} MB"))
    return results


# --- main -----------------------------------------------------------------------------------

SECTIONS = {"steps": run_steps, "loss": run_loss, "bf16": run_bf16, "inference": run_inference}


def parse_args():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", choices=list(SECTIONS), default=list(SECTIONS))
    parser.add_argument("--repeats", type=int, default=5, help="repeats at the default config")
    parser.add_argument("--paper-repeats", type=int, default=3,
                        help="repeats at the paper's config (about 10 s a step on 2 cores)")
    parser.add_argument("--loss-repeats", type=int, default=15,
                        help="interleaved step pairs for the loss overhead at the default config")
    parser.add_argument("--paper-crop", type=int, nargs=2, default=[256, 512])
    parser.add_argument("--paper-batches", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--inference-size", type=int, nargs=2, default=[384, 1248])
    parser.add_argument("--inference-precisions", nargs="+", default=["fp32", "bf16"],
                        choices=["fp32", "bf16"])
    parser.add_argument("--accuracy-steps", type=int, default=40,
                        help="training steps of fp32 and of bf16 compared")
    parser.add_argument("--accuracy-images", type=int, default=10,
                        help="images whose fp32 and bf16 predictions are compared")
    parser.add_argument("--data-root", type=Path, default=PROJECT / "data" / "synth" / "kitti",
                        help="a KITTI-2015-layout set for the bf16 comparison")
    parser.add_argument("--masks", type=Path, default=PROJECT / "data" / "masks" / "finetune.h5")
    parser.add_argument("--checkpoint", type=Path,
                        default=PROJECT / "models" / "finetune" / "model.pt",
                        help="trained weights whose fp32 and bf16 predictions are compared")
    parser.add_argument("--device", default=default_device())
    parser.add_argument("--threads", type=int, default=0,
                        help="CPU threads for torch (0: torch's default)")
    parser.add_argument("--tiny", action="store_true",
                        help="smoke test: tiny sizes, 1 repeat (figures mean nothing)")
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT)
    args = parser.parse_args()
    args.params = read_params()
    if args.tiny:
        args.repeats = args.paper_repeats = args.loss_repeats = 1
        # batch 2: at batch 1 the SPP's 64x64 pooling of a small crop leaves one value per channel
        args.paper_crop, args.paper_batches = [64, 128], [2]
        args.inference_size, args.accuracy_steps, args.accuracy_images = [64, 160], 2, 1
        args.params["pretrain"].update(crop=[32, 64], batch_size=2)
    return args


def main() -> None:
    args = parse_args()
    device = device_with_threads(args.device, args.threads)
    report = {"machine": machine_description(device), "tiny": args.tiny}
    if args.output.exists():  # keep the sections not rerun this time
        previous = json.loads(args.output.read_text())
        report = {**previous, **report}
    print(f"machine: {machine_label(report['machine'])}")
    for name in args.only:
        report[name] = SECTIONS[name](args)
    write_report(args.output, report)


if __name__ == "__main__":
    main()
