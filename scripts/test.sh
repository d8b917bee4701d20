#!/usr/bin/env bash
# The test suite: set up (see scripts/setup.sh), then run pytest on the LLVM backend.
#
# Two pytest workers (pytest-xdist), each test file in one of them: Dr.Jit compiles every new
# kernel on the thread that launches it, so a first run (an empty ~/.drjit kernel cache) is
# bound by compilation on one core; two processes compile on both (measured on 2 cores:
# 130 s against 216 s). MI_NERF_TEST_WORKERS=0 runs the tests in this process; options given
# to this script go to pytest after these (`-n 0` works too).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$MI_NERF_ROOT"
export MI_NERF_VARIANT=${MI_NERF_VARIANT:-llvm_ad_rgb}
exec "$MI_NERF_VENV/bin/python" -m pytest -n "${MI_NERF_TEST_WORKERS:-2}" --dist loadfile "$@"
