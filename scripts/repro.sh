#!/usr/bin/env bash
# Set up the environment if needed, then run the whole DVC pipeline on the embedded default.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
dvc repro "$@"
dvc metrics show
