#!/usr/bin/env bash
# Set up (once) and run the vlash demo: `./demo.sh [--key=value ...]` (see `vlash demo --help`).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"
bash scripts/bootstrap.sh
exec .venv/bin/vlash demo "$@"
