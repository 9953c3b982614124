#!/usr/bin/env bash
# Install vdamp and run the main job.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install -q -e .
exec vdamp bench paper "$@"
