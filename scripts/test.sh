#!/usr/bin/env bash
# The project's test command: sets up everything on a fresh machine (Rust toolchain assumed),
# then runs the Rust workspace tests (release: candle is ~250x slower in debug builds) and the
# Python package's tests.
set -euo pipefail
cd "$(dirname "$0")/.."

export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-1}"

# The HDF5 C library for the D4RL reader (training side only).
if ! pkg-config --exists hdf5 2>/dev/null && ! [[ -f /usr/include/hdf5/serial/hdf5.h ]]; then
  if [[ $(id -u) -eq 0 ]] && command -v apt-get >/dev/null; then
    echo "== installing libhdf5-dev"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libhdf5-dev pkg-config
  else
    echo "libhdf5-dev is missing: install it (apt-get install libhdf5-dev pkg-config)" >&2
    exit 1
  fi
fi

echo "== cargo test --release --workspace"
cargo test --release --workspace

# The Python client tests start the real server binary (default features, `tls` among them: the
# same build as `cargo run --release -p diar-server`).
echo "== cargo build --release -p diar-server -p diar-client"
cargo build --release -p diar-server -p diar-client
target_dir=$(cargo metadata --format-version 1 --no-deps | python3 -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')
export DIAR_SERVER_BIN="$target_dir/release/diar-server"
# The Python tests that need the server fail (not skip) when it is missing.
export DIAR_REQUIRE_SERVER=1

if [[ -f client/python/pyproject.toml ]]; then
  echo "== python: client/python"
  venv=.venv
  [[ -x $venv/bin/python ]] || python3 -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --upgrade pip
  "$venv/bin/python" -m pip install --quiet -e "client/python[test]"
  "$venv/bin/python" -m pytest -q client/python/tests
fi

# A 30-second soak: steady load with abandoned episodes; flat memory, every episode freed.
echo "== scripts/soak.sh --seconds 30"
./scripts/soak.sh --no-build --seconds 30

# deploy/: static validation and a live server + Prometheus check of the dashboard's queries.
echo "== scripts/check_deploy.sh"
DIAR_SERVER_BIN="$DIAR_SERVER_BIN" ./scripts/check_deploy.sh
