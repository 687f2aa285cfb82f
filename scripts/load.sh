#!/usr/bin/env bash
# Load test: one release diar-server on loopback, then `diar-client bench` at 1, 64, 256 and 1000
# concurrent episodes for each transport (unary Act, ActBatch, StreamEpisode). Prints a table
# (throughput, p50/p99/max, errors by code, server RSS) and checks the goal: 1000 episodes held
# with no error other than RESOURCE_EXHAUSTED shedding, and p99 at most 3x the single-episode p99
# of the same transport. Exit status 1 when the goal is missed. For ActBatch the baseline is one
# caller with one group (--group episodes in one call per step), the same call shape as under load:
# an ActBatch call's latency is that of its slowest episode, and a group of 16 carries ~7 re-plans.
# It runs at --batch-single-rate calls/s (default 2: 32 steps/s, well below saturation; at the
# 10 calls/s of the other baselines one group alone offers 160 steps/s and queues).
#
# The load is paced (--rate steps/s per episode, default 0.05: an open loop, like robots stepping
# at a fixed control rate) with few latents per plan (--num-samples, default 8). The default
# offers 50 steps/s at 1000 episodes, about half of what a 2-core machine serves in DIAR mode
# with random observations (~45 % of steps re-plan), so the p99 ratio measures concurrency,
# not queueing (docs/reliability.md). The single-episode baseline runs at --single-rate (default 10 steps/s) to have enough samples for
# its p99. The paper's 500 latents per plan is a different, compute-bound regime (see benches/).
# Episodes start at --start-rate per second (default 50: every start is a re-plan, so starting
# 1000 at once is a burst of 1000 plans, not the steady state); the measurement begins once the
# last episode has started and had one period (1/rate) to take its first step, plus 3 s;
# --duration is the measured window. The server runs --workers inference threads (default 2).
# Everything stays on 127.0.0.1 and every run is bounded by --duration. --repeat K runs the whole
# set K times, interleaved (so a noisy minute does not land on one shape only); each table row is
# then the run with the median p99 of its shape, the goal compares medians, and the p99 of every
# repeat is printed beside it.
#
#   scripts/load.sh                      # 30 s measured per run, 12 runs (about 14 minutes)
#   scripts/load.sh --duration 8         # shorter
#   scripts/load.sh --episodes "1 1000" --modes unary --rate 2
#
# Options: --duration S, --episodes "LIST", --modes "unary batch stream", --rate R,
# --single-rate R, --batch-single-rate R, --start-rate S, --workers N, --num-samples N,
# --group G (episodes per ActBatch call), --models DIR, --model NAME (the bundle the traffic
# uses, default maze2d-umaze), --repeat K, --port P, --out DIR (JSON reports, default
# target/load), --no-build.
set -euo pipefail
cd "$(dirname "$0")/.."

duration=30
episodes="1 64 256 1000"
modes="unary batch stream"
rate=0.05
single_rate=10
batch_single_rate=2
start_rate=50
workers=2
num_samples=8
group=16
models=models
port=50151
out=target/load
build=1
model=maze2d-umaze
repeat=1
while [[ $# -gt 0 ]]; do
  case $1 in
    --duration) duration=$2; shift 2 ;;
    --episodes) episodes=$2; shift 2 ;;
    --modes) modes=$2; shift 2 ;;
    --rate) rate=$2; shift 2 ;;
    --single-rate) single_rate=$2; shift 2 ;;
    --batch-single-rate) batch_single_rate=$2; shift 2 ;;
    --start-rate) start_rate=$2; shift 2 ;;
    --workers) workers=$2; shift 2 ;;
    --num-samples) num_samples=$2; shift 2 ;;
    --group) group=$2; shift 2 ;;
    --models) models=$2; shift 2 ;;
    --port) port=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --no-build) build=0; shift ;;
    --model) model=$2; shift 2 ;;
    --repeat) repeat=$2; shift 2 ;;
    -h|--help) sed -n '2,36p' "$0"; exit 0 ;;
    *) echo "unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done

source scripts/lib/release_server.sh
rm -f "$out"/run-*.json
start_release_server --default-model "$model" --max-episodes 1100 --workers "$workers"

echo "== load: $(date -u '+%Y-%m-%d %H:%M UTC'), $(nproc) cores, load average $(cut -d' ' -f1-3 /proc/loadavg)"
echo "   $rate steps/s per episode ($single_rate for the single-episode baseline, $batch_single_rate calls/s for one ActBatch group), $num_samples latents per plan,"
echo "   $duration s measured per run after starting $start_rate episodes/s and one step period, ActBatch groups of $group,"
echo "   $workers inference workers"
for k in $(seq 1 "$repeat"); do
for mode in $modes; do
  for n in $episodes; do
    flags=()
    case $mode in
      batch) flags+=(--batch --group "$group") ;;
      stream) flags+=(--stream) ;;
      unary) ;;
      *) echo "unknown mode $mode" >&2; exit 2 ;;
    esac
    conns=$(( n >= 256 ? 4 : 1 ))
    r=$rate
    [[ $n -eq 1 ]] && r=$single_rate
    # The baseline of ActBatch is one caller with one full group.
    [[ $mode == batch && $n -eq 1 ]] && { n=$group; r=$batch_single_rate; }
    ramp=$(python3 -c "print(0 if $n == 1 else max(2.0, $n / $start_rate))")
    warmup=$(python3 -c "print(3 if $n == 1 else $ramp + 1 / $r + 3)")
    total=$(python3 -c "print($duration + $warmup)")
    timeout "$(python3 -c "print(int($total) + 90)")" "$client_bin" --server "127.0.0.1:$port" bench --json \
      --episodes "$n" --duration "$total" --rate "$r" --ramp "$ramp" --warmup "$warmup" \
      --connections "$conns" --steps-per-episode 300 --num-samples "$num_samples" \
      --server-pid "$server_pid" --metrics "127.0.0.1:$metrics_port" --sample-every 1 --settle 30 \
      "${flags[@]}" >"$out/run-$mode-$n-$k.json"
    echo "   $mode x $n done ($k of $repeat)"
  done
done
done

python3 - "$out" <<'EOF'
import glob, json, os, sys

out = sys.argv[1]
p99 = lambda r: (r["latency"] or {}).get("p99_ms") or 0.0  # noqa: E731
shapes = {}
for p in glob.glob(os.path.join(out, "run-*.json")):
    r = json.load(open(p))
    shapes.setdefault((r["mode"], r["episodes_at_once"]), []).append(r)
# One row per shape: the run with the median p99 (the lower middle one for an even count).
runs, repeats = [], {}
for key, rs in shapes.items():
    rs.sort(key=p99)
    runs.append(rs[(len(rs) - 1) // 2])
    repeats[key] = [p99(r) for r in rs]
order = {"unary": 0, "batch": 1, "stream": 2}
runs.sort(key=lambda r: (order.get(r["mode"], 9), r["episodes_at_once"]))
print()
print("| transport | episodes | steps/s | calls/s | p50 ms | p99 ms | max ms | errors by code | server RSS max MiB | active after | p99 of each repeat |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
# The baseline of each transport: one episode, or for ActBatch one caller with one group.
is_base = lambda r: r["episodes_at_once"] == 1 or (r["mode"] == "batch" and r["group"] == r["episodes_at_once"])  # noqa: E731
single_n = {r["mode"]: r["episodes_at_once"] for r in runs if is_base(r)}
single = {}
ok = True
for r in runs:
    lat = r["latency"] or {}
    rss = (r["server"].get("rss_kib") or {}).get("max")
    errs = r["errors_by_code"] or {}
    end = (r.get("metrics_end") or {}).get("episodes_active")
    rss_s = f"{rss / 1024:.0f}" if rss else "-"
    errs_s = ", ".join(f"{k} {v}" for k, v in errs.items()) or "0"
    base = is_base(r)
    shape = f"{r['episodes_at_once']}" + (" (1 call)" if base and r["mode"] == "batch" else "")
    print(f"| {r['mode']} | {shape} | {r['steps_per_s']:.0f} | {r['calls_per_s']:.0f} | "
          f"{lat.get('p50_ms', 0):.2f} | {lat.get('p99_ms', 0):.2f} | {lat.get('max_ms', 0):.2f} | "
          f"{errs_s} | {rss_s} | {'-' if end is None else f'{end:.0f}'} | "
          f"{', '.join(f'{x:.1f}' for x in repeats[(r['mode'], r['episodes_at_once'])])} |")
    if base:
        single[r["mode"]] = lat.get("p99_ms")
print()
for r in runs:
    if r["episodes_at_once"] != max(x["episodes_at_once"] for x in runs if x["mode"] == r["mode"]):
        continue
    n, mode = r["episodes_at_once"], r["mode"]
    bad = {}  # over every repeat of the shape, not only the median one
    for x in shapes[(mode, n)]:
        for k, v in (x["errors_by_code"] or {}).items():
            if k != "RESOURCE_EXHAUSTED":
                bad[k] = bad.get(k, 0) + v
    p99_ms, base = p99(r) or None, single.get(mode)
    ratio = p99_ms / base if p99_ms and base else None
    held = not bad and (ratio is None or ratio <= 3.0) and r["steps"] > 0
    ok &= held
    ratio_s = f"{ratio:.2f}x the p99 of {single_n[mode]} episode(s) in one call" if ratio else "no baseline"
    print(f"goal {mode} x {n}: {'held' if held else 'MISSED'} (errors other than shedding: {bad or 0}; p99 {ratio_s})")
sys.exit(0 if ok else 1)
EOF
