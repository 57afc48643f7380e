#!/usr/bin/env bash
# Set up the environment if needed, run the whole DVC pipeline on the embedded default, then
# show what it gave: the pretrained and the finetuned model, side by side.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
dvc repro "$@"
lrstereo summary
