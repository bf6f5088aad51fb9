#!/usr/bin/env bash
# The README's test command: installs what the tests need when it is missing, then runs
# every test of the workspace in the release profile, so it reuses what
# `cargo run --release` built. Extra arguments go to `cargo test` in place of
# `--workspace`, e.g. `scripts/test.sh --workspace sessions::` (a name filter; `-p CRATE`
# would resolve that crate's features alone and build it a second time).
#
# Prerequisites:
# - Debian packages mesa-vulkan-drivers (wgpu's CPU adapter for the GUI tests), xvfb and
#   xauth (the real window under xvfb-run): installed with apt-get when run as root,
#   else named and the run stops.
# - The Python readers of tests/support/requirements.txt, in a virtual environment of
#   the project's own (target/test-venv; the system's Python is left alone), put first
#   on PATH for the tests.
set -euo pipefail
cd "$(dirname "$0")/.."

say() { echo "scripts/test.sh: $*" >&2; }

apt_packages=(mesa-vulkan-drivers xvfb xauth)
if command -v dpkg >/dev/null 2>&1; then
  missing=()
  for p in "${apt_packages[@]}"; do
    dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
  done
  if [ ${#missing[@]} -gt 0 ]; then
    if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
      say "installing ${missing[*]}"
      apt-get update -qq || say "apt-get update failed; trying the install with the lists there are"
      DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null \
        || { say "could not install ${missing[*]} (apt-get install failed)"; exit 1; }
    else
      say "missing Debian packages: ${missing[*]}; install them first (as root: apt-get install ${missing[*]})"
      exit 1
    fi
  fi
else
  say "no dpkg here: make sure a Vulkan driver (Mesa lavapipe) and xvfb-run are installed"
fi

venv=target/test-venv
requirements=tests/support/requirements.txt
stamp="$venv/.requirements"
if ! cmp -s "$requirements" "$stamp" 2>/dev/null; then
  command -v python3 >/dev/null 2>&1 || { say "python3 not found: the interop tests need Python 3 with venv"; exit 1; }
  if [ ! -x "$venv/bin/python3" ]; then
    say "creating $venv"
    if ! python3 -m venv "$venv" 2>/dev/null; then
      rm -rf "$venv"
      if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv >/dev/null || true
      fi
      python3 -m venv "$venv" || { say "python3 -m venv failed: install python3-venv"; exit 1; }
    fi
  fi
  say "installing the Python readers ($requirements) into $venv"
  "$venv/bin/python3" -m pip install --quiet --disable-pip-version-check -r "$requirements" \
    || { say "pip could not install $(grep -v '^#' "$requirements" | tr '\n' ' ')(see above)"; exit 1; }
  cp "$requirements" "$stamp"
fi
export PATH="$PWD/$venv/bin:$PATH"
python3 -c "import pyigtl, mcap, SimpleITK, nrrd" \
  || { say "$venv lacks pyigtl, mcap, SimpleITK or pynrrd: remove $venv and run again"; exit 1; }

if [ $# -eq 0 ]; then
  set -- --workspace
fi
exec cargo test --release --locked --no-fail-fast "$@"
