#!/usr/bin/env bash
# Set up the environment if needed, then run the whole test suite.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
# pytest exits 5 when it collects no test: with `set -e` that fails the run, as it should.
python -m pytest -q -p no:cacheprovider "$@"
