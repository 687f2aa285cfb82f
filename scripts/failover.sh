#!/usr/bin/env bash
# Failover under load: two release diar-servers (A and B) on loopback with one resume key and the
# same bundles; `diar-client bench --resumable --fallback B` drives --episodes paced resumable
# episodes on A; --kill-at seconds in, A is SIGKILLed (no drain, no goodbye). Every episode
# must go on on B: the client finds A gone, resumes the episode on B from its last token and
# sends the lost step again there, inside the same step call.
#
# Prints the bench's steps, failovers, lost episodes and errors by code, the latency of the
# failover steps (p50/p99/max: the failed call to A + ResumeEpisode on B + the step on B) beside
# the plain steps', and B's resume counters; checks the goal: 0 lost episodes, 0 failed step
# calls, at least one failover per episode live on A at the kill. Exit status 1 when missed.
#
#   scripts/failover.sh                          # 32 episodes at 10 steps/s, kill at 8 s of 20
#   scripts/failover.sh --episodes 128 --rate 5 --duration 30 --kill-at 12
#
# Options: --episodes N, --rate R (steps/s per episode), --duration S, --kill-at S,
# --num-samples N, --model NAME (default maze2d-umaze), --models DIR, --port P (A on P, B on
# P+2, metrics on +1), --out DIR (default target/failover), --no-build.
set -euo pipefail
cd "$(dirname "$0")/.."

episodes=32
rate=10
duration=20
kill_at=8
num_samples=8
model=maze2d-umaze
models=models
port=50171
out=target/failover
build=1
while [[ $# -gt 0 ]]; do
  case $1 in
    --episodes) episodes=$2; shift 2 ;;
    --rate) rate=$2; shift 2 ;;
    --duration) duration=$2; shift 2 ;;
    --kill-at) kill_at=$2; shift 2 ;;
    --num-samples) num_samples=$2; shift 2 ;;
    --model) model=$2; shift 2 ;;
    --models) models=$2; shift 2 ;;
    --port) port=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --no-build) build=0; shift ;;
    -h|--help) sed -n '2,19p' "$0"; exit 0 ;;
    *) echo "unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done

export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-1}"
[[ $build -eq 1 ]] && cargo build --release -q -p diar-server -p diar-client
target_dir=$(cargo metadata --format-version 1 --no-deps | python3 -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')
server_bin=${DIAR_SERVER_BIN:-$target_dir/release/diar-server}
client_bin=$target_dir/release/diar-client
mkdir -p "$out"
key="$out/resume.key"
head -c 64 /dev/urandom >"$key"
port_b=$((port + 2))

pids=()
cleanup() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; }
trap cleanup EXIT
start() { # name port
  "$server_bin" --addr "127.0.0.1:$2" --metrics-addr "127.0.0.1:$(($2 + 1))" --models "$models" \
    --default-model "$model" --resume-key-file "$key" --log warn >"$out/server-$1.log" 2>&1 &
  pids+=($!)
}
start a "$port"
pid_a=${pids[0]}
start b "$port_b"
"$client_bin" --server "127.0.0.1:$port" health --wait 60 >/dev/null
"$client_bin" --server "127.0.0.1:$port_b" health --wait 60 >/dev/null

echo "== failover: $(date -u '+%Y-%m-%d %H:%M UTC'), $(nproc) cores, load average $(cut -d' ' -f1-3 /proc/loadavg)"
echo "   $episodes resumable episodes at $rate steps/s on A, $num_samples latents per plan, SIGKILL A at $kill_at s of $duration s"
ramp=$(python3 -c "print(min(2.0, $kill_at / 4))")
timeout "$(python3 -c "print(int($duration) + 90)")" "$client_bin" --server "127.0.0.1:$port" bench --json \
  --resumable --fallback "127.0.0.1:$port_b" --episodes "$episodes" --duration "$duration" --rate "$rate" \
  --ramp "$ramp" --steps-per-episode 100000 --num-samples "$num_samples" >"$out/bench.json" &
bench=$!
sleep "$kill_at"
kill -9 "$pid_a"
echo "   A killed at $(date -u '+%H:%M:%S')"
wait "$bench"
curl -s "http://127.0.0.1:$((port_b + 1))/metrics" | grep -E '^diar_episode_resumes_total|^diar_resume_token_bytes_(sum|count)' >"$out/metrics-b.txt" || true

python3 - "$out" "$episodes" <<'EOF'
import json, sys

out, episodes = sys.argv[1], int(sys.argv[2])
r = json.load(open(f"{out}/bench.json"))
fo, plain = r.get("latency_failover") or {}, r.get("latency_plain") or {}
print()
print("| steps | steps/s | failovers | episodes lost | failed calls | plain p50 / p99 ms | failover p50 / p99 / max ms |")
print("|---|---|---|---|---|---|---|")
print(f"| {r['steps']} | {r['steps_per_s']:.0f} | {r['failovers']} | {r['episodes_lost']} | {r['errors']} "
      f"{r['errors_by_code'] or ''} | {plain.get('p50_ms', 0):.2f} / {plain.get('p99_ms', 0):.2f} | "
      f"{fo.get('p50_ms', 0):.2f} / {fo.get('p99_ms', 0):.2f} / {fo.get('max_ms', 0):.2f} |")
print()
print(open(f"{out}/metrics-b.txt").read().strip() or "(no metrics from B)")
ok = r["episodes_lost"] == 0 and r["errors"] == 0 and r["failovers"] >= episodes
print(f"\ngoal: {'held' if ok else 'MISSED'} (0 lost episodes, 0 failed calls, every episode failed over once)")
sys.exit(0 if ok else 1)
EOF
