#!/usr/bin/env bash
# Install vdamp and run the main job, the live demo (the README's first command); flags go to
# vdamp demo (vdamp demo --help).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install -q -e .
exec vdamp demo "$@"
