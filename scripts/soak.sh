#!/usr/bin/env bash
# Soak: a release diar-server on loopback under a steady paced load for --seconds (default 600),
# unary and streamed episodes at once, every --abandon-every'th episode abandoned (never ended:
# the idle TTL reaps unary ones, a dropped stream frees its own). Asserts, and exits 1 otherwise:
#   * no error other than RESOURCE_EXHAUSTED shedding;
#   * diar_episodes_active returns to 0 after the load (within 30 s; the TTL is --ttl);
#   * flat memory: the server's peak RSS after the first quarter of the run exceeds the peak of
#     the first quarter by at most --rss-growth-mib (default 32 MiB), and the RSS once every
#     episode is gone is at most that same bound above the first quarter's peak.
#
#   scripts/soak.sh                  # 10 minutes
#   scripts/soak.sh --seconds 30     # the short version (CI)
#
# Options: --seconds S, --episodes N (per transport, default 64), --rate R (steps/s per
# episode, default 2), --steps-per-episode N (default 10), --abandon-every K (default 4),
# --ttl DURATION (default 5s), --num-samples N (default 16), --rss-growth-mib M, --models DIR, --model NAME (the
# bundle the traffic uses, default maze2d-umaze),
# --port P, --out DIR (default target/soak), --no-build.
set -euo pipefail
cd "$(dirname "$0")/.."

seconds=600
episodes=64
rate=2
steps=10
abandon=4
ttl=5s
num_samples=16
growth_mib=32
models=models
port=50161
out=target/soak
build=1
model=maze2d-umaze
while [[ $# -gt 0 ]]; do
  case $1 in
    --seconds) seconds=$2; shift 2 ;;
    --episodes) episodes=$2; shift 2 ;;
    --rate) rate=$2; shift 2 ;;
    --steps-per-episode) steps=$2; shift 2 ;;
    --abandon-every) abandon=$2; shift 2 ;;
    --ttl) ttl=$2; shift 2 ;;
    --num-samples) num_samples=$2; shift 2 ;;
    --rss-growth-mib) growth_mib=$2; shift 2 ;;
    --models) models=$2; shift 2 ;;
    --port) port=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --no-build) build=0; shift ;;
    --model) model=$2; shift 2 ;;
    -h|--help) sed -n '2,18p' "$0"; exit 0 ;;
    *) echo "unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done
[[ $seconds -ge 10 && $seconds -le 3600 ]] || { echo "--seconds must be in 10..3600" >&2; exit 2; }

source scripts/lib/release_server.sh
start_release_server --default-model "$model" --episode-ttl "$ttl"

echo "== soak: $(date -u '+%Y-%m-%d %H:%M UTC'), $(nproc) cores, load average $(cut -d' ' -f1-3 /proc/loadavg)"
echo "   $seconds s, $episodes unary + $episodes streamed episodes at $rate steps/s, $steps steps each,"
echo "   every ${abandon}th abandoned, TTL $ttl, $num_samples latents per plan"
sample_every=$(( seconds >= 120 ? 5 : 1 ))
common=(--episodes "$episodes" --duration "$seconds" --rate "$rate" --ramp 2 --steps-per-episode "$steps"
  --abandon-every "$abandon" --num-samples "$num_samples" --sample-every "$sample_every" --json)
# The unary run samples the server (RSS, /metrics) and waits for it to settle; the stream run
# only drives load.
timeout $((seconds + 120)) "$client_bin" --server "127.0.0.1:$port" bench "${common[@]}" \
  --server-pid "$server_pid" --metrics "127.0.0.1:$metrics_port" --settle 30 >"$out/unary.json" &
unary=$!
timeout $((seconds + 120)) "$client_bin" --server "127.0.0.1:$port" bench "${common[@]}" --stream \
  --connections 2 >"$out/stream.json" &
stream=$!
wait "$unary" "$stream"
# The RSS once both runs are done and every episode is gone.
settled_rss=$(awk '/^VmRSS:/ {print $2}' "/proc/$server_pid/status")
active=$(python3 -c 'import sys, urllib.request; print(urllib.request.urlopen(sys.argv[1], timeout=5).read().decode())' \
  "http://127.0.0.1:$metrics_port/metrics" 2>/dev/null | awk '$1 == "diar_episodes_active" {print $2}' || true)

python3 - "$out" "$growth_mib" "$settled_rss" "${active:-}" <<'EOF'
import json, os, sys

out, growth_mib, settled_rss, active = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
u = json.load(open(os.path.join(out, "unary.json")))
s = json.load(open(os.path.join(out, "stream.json")))
rss = u["server"]["rss_kib"]
series = u["server"]["series"]["rss_kib"]
bound = growth_mib * 1024
q_peak = rss["max_first_quarter"]
print()
print("| transport | episodes | steps | steps/s | p50 ms | p99 ms | max ms | errors by code | started | completed | abandoned |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
for r in (u, s):
    lat = r["latency"] or {}
    errs = ", ".join(f"{k} {v}" for k, v in (r["errors_by_code"] or {}).items()) or "0"
    print(f"| {r['mode']} | {r['episodes_at_once']} | {r['steps']} | {r['steps_per_s']:.0f} | {lat.get('p50_ms', 0):.2f} | "
          f"{lat.get('p99_ms', 0):.2f} | {lat.get('max_ms', 0):.2f} | {errs} | {r['episodes_started']} | "
          f"{r['episodes_completed']} | {r['episodes_abandoned']} |")
print()
n = len(series)
marks = [series[min(n - 1, round(i * (n - 1) / 8))] for i in range(9)] if n else []
print("server RSS over the run (t s: MiB): " + ", ".join(f"{t:.0f}: {v / 1024:.1f}" for t, v in marks))
print(f"RSS first {rss['first'] / 1024:.1f} MiB, peak of the first quarter {q_peak / 1024:.1f} MiB, "
      f"peak after it +{rss['growth_after_first_quarter'] / 1024:.1f} MiB, max {rss['max'] / 1024:.1f} MiB, "
      f"after settling {settled_rss / 1024:.1f} MiB (bound: +{growth_mib:.0f} MiB)")
print(f"episodes_active: max {u['server']['episodes_active']['max']:.0f}, settled to 0 in "
      f"{u['settle_s'] if u['settle_s'] is not None else 'never'} s, now {active or '?'}")
fails = []
for r in (u, s):
    bad = {k: v for k, v in (r["errors_by_code"] or {}).items() if k != "RESOURCE_EXHAUSTED"}
    if bad:
        fails.append(f"{r['mode']} errors {bad}")
    if r["steps"] == 0:
        fails.append(f"{r['mode']} made no step")
if u["settle_s"] is None or active not in ("0", ""):
    fails.append(f"episodes_active did not return to 0 (now {active})")
if rss["growth_after_first_quarter"] > bound:
    fails.append(f"RSS grew {rss['growth_after_first_quarter'] / 1024:.1f} MiB after the first quarter")
if settled_rss > q_peak + bound:
    fails.append(f"RSS after settling is {(settled_rss - q_peak) / 1024:.1f} MiB above the first quarter's peak")
print("soak: " + ("held" if not fails else "FAILED: " + "; ".join(fails)))
sys.exit(1 if fails else 0)
EOF
