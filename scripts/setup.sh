#!/usr/bin/env bash
# Set-up shared by scripts/main.sh and scripts/test.sh; source it, do not run it.
#
# 1. Creates (or reuses) the virtual environment $MI_NERF_VENV (default: .venv in the
#    repository) and installs mi-nerf with its test dependencies; it reinstalls only when
#    pyproject.toml changed.
# 2. Makes sure Dr.Jit's LLVM backend works. Debian's LLVM 14-16 abort on AVX-512 CPUs
#    ("LLVM ERROR: Cannot select ... fminimum"); LLVM 19 works. When the probe fails,
#    it looks for a newer libLLVM on the machine, installs Debian's libllvm19 where it
#    runs as root with apt, and otherwise stops with a message saying what to install.
#    The working library is exported as DRJIT_LIBLLVM_PATH.
set -euo pipefail

MI_NERF_ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
MI_NERF_VENV=${MI_NERF_VENV:-$MI_NERF_ROOT/.venv}
export MI_NERF_ROOT MI_NERF_VENV

_mi_nerf_fail() { echo "mi-nerf set-up: $*" >&2; exit 1; }

_mi_nerf_python=${PYTHON:-python3}
command -v "$_mi_nerf_python" >/dev/null || _mi_nerf_fail "no '$_mi_nerf_python' on PATH; install Python 3.10 or newer (Debian: apt-get install python3 python3-venv)"
"$_mi_nerf_python" -c 'import sys; sys.exit(sys.version_info < (3, 10))' \
  || _mi_nerf_fail "$("$_mi_nerf_python" --version 2>&1) is too old; mi-nerf needs Python 3.10 or newer"

if [ ! -x "$MI_NERF_VENV/bin/python" ]; then
  echo "mi-nerf set-up: creating the virtual environment $MI_NERF_VENV" >&2
  "$_mi_nerf_python" -m venv "$MI_NERF_VENV" \
    || _mi_nerf_fail "could not create a virtual environment (Debian: apt-get install python3-venv)"
fi

_mi_nerf_stamp="$MI_NERF_VENV/.mi-nerf-installed"
_mi_nerf_want=$(cat "$MI_NERF_ROOT/pyproject.toml" | sha1sum | cut -c1-40)
if [ ! -f "$_mi_nerf_stamp" ] || [ "$(cat "$_mi_nerf_stamp")" != "$_mi_nerf_want" ]; then
  echo "mi-nerf set-up: installing mi-nerf and its dependencies into $MI_NERF_VENV" >&2
  "$MI_NERF_VENV/bin/python" -m pip install -q --disable-pip-version-check --upgrade pip
  "$MI_NERF_VENV/bin/python" -m pip install -q --disable-pip-version-check -e "$MI_NERF_ROOT[test]" \
    || _mi_nerf_fail "pip could not install mi-nerf (see the messages above)"
  echo "$_mi_nerf_want" > "$_mi_nerf_stamp"
fi

# Runs one small kernel that uses dr.minimum (which LLVM <= 16 cannot select on AVX-512)
# in a child process, because a broken LLVM aborts the whole process.
# (The subshell keeps bash's "Aborted" report of a crashing probe off the terminal.)
_mi_nerf_llvm_works() {
  ( "$MI_NERF_VENV/bin/python" - <<'PY'
import drjit as dr
from drjit.llvm import Float
x = dr.minimum(dr.arange(Float, 64) * 0.5, 3.0)
assert x.numpy().max() == 3.0
PY
    exit $?  # a second command, so that the subshell (not this shell) waits for the probe
  ) >/dev/null 2>&1
}

_mi_nerf_candidates() {
  # Newest first: every libLLVM of version 17 or later in the usual library folders.
  ls /usr/lib/x86_64-linux-gnu/libLLVM*.so* /usr/lib/aarch64-linux-gnu/libLLVM*.so* \
     /usr/lib/llvm-*/lib/libLLVM*.so* /usr/local/lib/libLLVM*.so* 2>/dev/null \
    | grep -E 'LLVM(-|\.so\.)(1[7-9]|[2-9][0-9])' | sort -t- -k2 -V -r || true
}

_mi_nerf_pick_llvm() {
  local lib
  for lib in $(_mi_nerf_candidates); do
    if DRJIT_LIBLLVM_PATH="$lib" _mi_nerf_llvm_works; then
      export DRJIT_LIBLLVM_PATH="$lib"
      return 0
    fi
  done
  return 1
}

if ! _mi_nerf_llvm_works; then
  if ! _mi_nerf_pick_llvm; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
      echo "mi-nerf set-up: Dr.Jit found no working libLLVM; installing Debian's libllvm19" >&2
      { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19; } >/dev/null 2>&1 \
        || _mi_nerf_fail "apt-get could not install libllvm19 (try: apt-get update && apt-get install libllvm19)"
      _mi_nerf_pick_llvm || _mi_nerf_llvm_works \
        || _mi_nerf_fail "libllvm19 is installed but Dr.Jit's LLVM backend still fails; set DRJIT_LIBLLVM_PATH to a working libLLVM (version 17 or later)"
    else
      _mi_nerf_fail "Dr.Jit's LLVM backend needs libLLVM 17 or later (LLVM 14-16 abort on AVX-512 CPUs). Install it (Debian 12: 'sudo apt-get install libllvm19') or set DRJIT_LIBLLVM_PATH to its libLLVM.so, then run this again."
    fi
  fi
fi

# The viewer's browser test drives Debian's Chromium (through chromedriver): install both
# where this runs as root with apt, as libllvm19 above; elsewhere that one test says what is missing.
if ! command -v chromium >/dev/null || ! command -v chromedriver >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "mi-nerf set-up: installing Debian's chromium and chromium-driver (the viewer's browser test)" >&2
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver; } >/dev/null 2>&1 \
      || echo "mi-nerf set-up: apt-get could not install chromium chromium-driver; the browser test will fail" >&2
  fi
fi
