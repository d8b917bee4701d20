#!/usr/bin/env bash
# The test suite: set up (see scripts/setup.sh), then run pytest on the LLVM backend.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$MI_NERF_ROOT"
export MI_NERF_VARIANT=${MI_NERF_VARIANT:-llvm_ad_rgb}
exec "$MI_NERF_VENV/bin/python" -m pytest "$@"
