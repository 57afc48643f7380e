"""Stage stats: pixel statistics (paper Table 1) of the pretraining and finetuning sets."""

import sys
from pathlib import Path

from portable_start import start_pinned_if_portable

start_pinned_if_portable(__name__)  # before torch and numpy load: their imports paid once

from stage_params import dataset_reader, load_params, pin_kernels

from pipeline.errors import exit_code_of
from pipeline.output_files import write_json
from pipeline.pixel_statistics import pixel_statistics

OUT = Path("results/stats/metrics.json")


def main() -> int:
    params = load_params()
    pin_kernels(params)
    data = params["data"]
    stats = {}
    for name in data:
        reader = dataset_reader(data, name)
        if reader[0].foreground is None:
            print(f"stats: {name} ({data[name]['kind']}) has no ground-truth foreground; skipped")
            continue
        stats[name] = pixel_statistics(reader, progress=True)
    write_json(OUT, stats)
    return 0


if __name__ == "__main__":
    sys.exit(exit_code_of(main, "stage stats"))
