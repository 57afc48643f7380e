"""Stage stats: pixel statistics (paper Table 1) of the pretraining and finetuning sets."""

import json
import sys
from pathlib import Path

import yaml

from pipeline.datasets import reader_from_section
from pipeline.stats import pixel_statistics

OUT = Path("results/stats/metrics.json")


def main() -> int:
    data = yaml.safe_load(Path("params.yaml").read_text())["data"]
    stats = {}
    for name, dataset in data.items():
        reader = reader_from_section(dataset)
        if reader[0].foreground is None:
            print(f"stats: {name} ({dataset['kind']}) has no ground-truth foreground; skipped")
            continue
        stats[name] = pixel_statistics(reader, progress=True)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(stats, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
