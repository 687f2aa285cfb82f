#!/usr/bin/env bash
# The project's test command: sets up everything on a fresh machine (Rust toolchain assumed),
# then runs the Rust workspace tests (release: candle is ~250x slower in debug builds) and the
# Python package's tests.
set -euo pipefail
cd "$(dirname "$0")/.."

export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-1}"

echo "== cargo test --release --workspace"
cargo test --release --workspace

if [[ -f client/python/pyproject.toml ]]; then
  echo "== python: client/python"
  venv=.venv
  [[ -x $venv/bin/python ]] || python3 -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --upgrade pip
  "$venv/bin/python" -m pip install --quiet -e "client/python[test]"
  "$venv/bin/python" -m pytest -q client/python/tests
fi
