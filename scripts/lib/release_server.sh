# Sourced by scripts/load.sh and scripts/soak.sh: builds (unless build=0) and locates the release
# binaries, then starts diar-server on 127.0.0.1:$port (metrics on $port + 1) with the extra
# flags given, logs to $out/server.log, stops it on exit, and waits until it is healthy.
# Sets server_bin, client_bin, metrics_port and server_pid.
start_release_server() {
  export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-1}"
  if [[ $build -eq 1 ]]; then
    cargo build --release -q -p diar-server -p diar-client
  fi
  local target_dir
  target_dir=$(cargo metadata --format-version 1 --no-deps | python3 -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')
  server_bin=${DIAR_SERVER_BIN:-$target_dir/release/diar-server}
  client_bin=$target_dir/release/diar-client
  mkdir -p "$out"
  metrics_port=$((port + 1))
  "$server_bin" --addr "127.0.0.1:$port" --metrics-addr "127.0.0.1:$metrics_port" --models "$models" \
    "$@" --log warn >"$out/server.log" 2>&1 &
  server_pid=$!
  trap 'kill "$server_pid" 2>/dev/null || true; wait "$server_pid" 2>/dev/null || true' EXIT
  "$client_bin" --server "127.0.0.1:$port" health --wait 60 >/dev/null
}
