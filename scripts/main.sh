#!/usr/bin/env bash
# The main job: set up (see scripts/setup.sh), then run `mi-nerf demo` with any options given.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$MI_NERF_ROOT"
exec "$MI_NERF_VENV/bin/mi-nerf" demo "$@"
