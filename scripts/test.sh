#!/usr/bin/env bash
# The whole test suite, from a fresh clone: installs what the tests need, then runs
#   cargo fmt --check, cargo clippy (warnings are errors), cargo test --workspace and pytest.
# One release build serves the Rust tests, the wheel and the benches.
#
# Usage: scripts/test.sh            (TASKSEQ_VENV overrides the venv location, default .venv)
set -euo pipefail
cd "$(dirname "$0")/.."

VENV="${TASKSEQ_VENV:-.venv}"
export MATURIN_NO_INSTALL_RUST=1   # fail fast instead of downloading a toolchain
export CARGO_TERM_COLOR="${CARGO_TERM_COLOR:-never}"

step() { printf '\n==> %s\n' "$*"; }

step "Python environment ($VENV)"
if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install --quiet --upgrade pip
"$VENV/bin/python" -m pip install --quiet -r tests/requirements.txt

step "system tools (rsvg-convert renders the figures)"
if ! command -v rsvg-convert > /dev/null; then
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get install -y -q librsvg2-bin > /dev/null 2>&1 \
    || { $SUDO apt-get update -q > /dev/null && $SUDO apt-get install -y -q librsvg2-bin > /dev/null; }
fi
rsvg-convert --version

step "cargo fmt --check"
cargo fmt --all -- --check

step "cargo clippy --all-targets -- -D warnings"
cargo clippy --workspace --all-targets --release -- -D warnings

step "cargo test --workspace --release"
cargo test --workspace --release

step "build and install the wheel"
rm -rf target/wheels
"$VENV/bin/maturin" build --release --quiet -m crates/taskseq-py/Cargo.toml --out target/wheels -i "$VENV/bin/python"
"$VENV/bin/python" -m pip install --quiet --force-reinstall --no-deps target/wheels/taskseq-*.whl

step "pytest"
# pytest exits 5 when it collects no test: that is a failure here, and set -e makes it one.
"$VENV/bin/python" -m pytest tests/python -q
