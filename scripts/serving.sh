#!/usr/bin/env bash
# Serving benchmark: DIAR mode end to end, the way a simulator uses the server (issue #19 items 3
# and 4). For each server setting (inference workers x compute threads) it starts a release
# diar-server on loopback over models/ and runs two diar-eval loops in the real MuJoCo envs:
#
#   closed  --concurrent 4 episodes at once, each stepping back to back through unary Act, with the
#           bundle's shipped defaults (maze2d-umaze: n = 500, DDIM-10, mode diar);
#           goal: step p50 <= 30 ms and p99 <= 120 ms (client-observed, per Act call);
#   vector  one ActBatch call per step for --vector 20 envs, mode diar, n = 100;
#           goal: >= 150 env steps/s.
#
# and prints one table row per setting: client-observed step latency p50/p99, env steps/s, the
# share of steps that re-planned and the plans each made (1 + re-samples), the server's own time
# (ActResponse.server_time_us, arrival to answer, queueing included) of the steps that did not
# re-plan (goal: p99 <= 0.2 ms) and of those that did, and the vector loop's D4RL score (± its
# standard error over episodes). The JSON reports stay in --out.
#
#   scripts/serving.sh                                   # settings 1x1 2x1 1x2 2x2 default
#   scripts/serving.sh --settings "default" --no-build   # the shipped defaults only
#   scripts/serving.sh --max-steps 100                   # shorter episodes (quicker, noisier)
#
# A setting is WxT (--workers W --compute-threads T; re-plan workers default to W - 1, at least
# 1), WxTxR (and --replan-workers R) or `default` (no flags: one worker and one compute thread
# per core, std::thread::available_parallelism, one worker kept free of re-plans). RAYON_NUM_THREADS is cleared so
# that the server's own defaults apply. Options: --settings "LIST", --episodes N (closed-loop
# episodes, default 4), --concurrent K (default 4), --vector K (default 20), --vector-episodes N
# (default 20: one round), --vector-samples N (default 100), --max-steps N (default: full
# 300-step episodes), --env NAME (default maze2d-umaze), --models DIR, --port P, --out DIR
# (default target/serving), --python PY (default .venv/bin/python; needs diar-sim[client]),
# --only closed|vector, --repeat K (each setting K times, interleaved), --option KEY=VALUE (an
# EpisodeOptions field for both loops, e.g. reuse_steps=4; repeatable), --no-build.
set -euo pipefail
cd "$(dirname "$0")/.."

settings="1x1 2x1 1x2 2x2 default"
episodes=4
concurrent=4
vector=20
vector_episodes=20
vector_samples=100
max_steps=
env=maze2d-umaze
models=models
port=50171
out=target/serving
python=${PYTHON:-.venv/bin/python}
only=
repeat=1
build=1
opts=()
while [[ $# -gt 0 ]]; do
  case $1 in
    --settings) settings=$2; shift 2 ;;
    --episodes) episodes=$2; shift 2 ;;
    --concurrent) concurrent=$2; shift 2 ;;
    --vector) vector=$2; shift 2 ;;
    --vector-episodes) vector_episodes=$2; shift 2 ;;
    --vector-samples) vector_samples=$2; shift 2 ;;
    --max-steps) max_steps=$2; shift 2 ;;
    --env) env=$2; shift 2 ;;
    --models) models=$2; shift 2 ;;
    --port) port=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --python) python=$2; shift 2 ;;
    --only) only=$2; shift 2 ;;
    --repeat) repeat=$2; shift 2 ;;
    --option) opts+=(--option "$2"); shift 2 ;;
    --no-build) build=0; shift ;;
    -h|--help) sed -n '2,29p' "$0"; exit 0 ;;
    *) echo "unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done
[[ -x $python ]] || command -v "$python" >/dev/null || { echo "no python at $python (--python, or ./scripts/test.sh to create .venv)" >&2; exit 2; }
"$python" -c "import diar_sim.evaluate, grpc" 2>/dev/null || { echo "$python cannot import diar_sim with grpcio (pip install -e 'client/python[client]')" >&2; exit 2; }

if [[ $build -eq 1 ]]; then
  cargo build --release -q -p diar-server -p diar-client
fi
target_dir=$(cargo metadata --format-version 1 --no-deps | python3 -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')
server_bin=${DIAR_SERVER_BIN:-$target_dir/release/diar-server}
client_bin=$target_dir/release/diar-client
mkdir -p "$out"
rm -f "$out"/*-closed.json "$out"/*-vector.json
unset RAYON_NUM_THREADS DIAR_WORKERS DIAR_COMPUTE_THREADS
server_pid=
stop_server() {
  if [[ -n $server_pid ]]; then
    kill "$server_pid" 2>/dev/null || true
    wait "$server_pid" 2>/dev/null || true
    server_pid=
  fi
}
trap stop_server EXIT

short=()
[[ -n $max_steps ]] && short=(--max-steps "$max_steps")
addr=127.0.0.1:$port
for r in $(seq 1 "$repeat"); do
  for s in $settings; do
    flags=()
    if [[ $s != default ]]; then
      [[ $s =~ ^([0-9]+)x([0-9]+)(x([0-9]+))?$ ]] || { echo "setting $s: expected WxT, WxTxR or default" >&2; exit 2; }
      flags=(--workers "${BASH_REMATCH[1]}" --compute-threads "${BASH_REMATCH[2]}")
      [[ -n ${BASH_REMATCH[4]} ]] && flags+=(--replan-workers "${BASH_REMATCH[4]}")
    fi
    "$server_bin" --addr "$addr" --metrics-addr "127.0.0.1:$((port + 1))" --models "$models" \
      --default-model "$env" "${flags[@]}" --log info >"$out/server-$s.log" 2>&1 &
    server_pid=$!
    "$client_bin" --server "$addr" health --wait 60 >/dev/null
    echo "== $s (run $r): $(sed 's/\x1b\[[0-9;]*m//g' "$out/server-$s.log" | grep -o 'workers=.*cores=[0-9]*' | head -1)" >&2
    if [[ $only != vector ]]; then
      "$python" -m diar_sim.evaluate --server "$addr" --env "$env" --episodes "$episodes" --seeds 1 \
        --first-episode $(( (r - 1) * episodes )) --concurrent "$concurrent" "${short[@]}" "${opts[@]}" --quiet \
        --out "$out/$s-r$r-closed.json" >/dev/null 2>"$out/eval.log" || { tail -20 "$out/eval.log" >&2; exit 1; }
    fi
    if [[ $only != closed ]]; then
      "$python" -m diar_sim.evaluate --server "$addr" --env "$env" --episodes "$vector_episodes" --seeds 1 \
        --first-episode $(( (r - 1) * vector_episodes )) --vector "$vector" --mode diar \
        --num-samples "$vector_samples" "${short[@]}" "${opts[@]}" --quiet --out "$out/$s-r$r-vector.json" >/dev/null 2>"$out/eval.log" || { tail -20 "$out/eval.log" >&2; exit 1; }
    fi
    stop_server
  done
done

python3 - "$out" "$settings" "$repeat" <<'EOF'
import json, os, sys
out, settings, repeat = sys.argv[1], sys.argv[2].split(), int(sys.argv[3])
def load(s, r, kind):
    p = os.path.join(out, f"{s}-r{r}-{kind}.json")
    return json.load(open(p)) if os.path.exists(p) else None
def ms(d, k):
    return f"{d[k]:.2f}" if d and d.get("count") else "-"
def replanning(res):
    # Share of steps that re-planned, and plans per re-planning step (1 + its re-samples).
    o = res["overall"]
    replans = sum(o["replans_per_episode"].values()) * o["episodes"]
    resamples = sum(int((e.get("server_summary") or {}).get("resamples", 0)) for e in res["episodes"])  # uint64: a string in JSON
    return f"{100 * replans / o['steps']:.0f} % x {(replans + resamples) / max(replans, 1):.2f}"
def row_closed(res):
    if res is None:
        return ["-"] * 6
    lat = res["latency_ms"]
    return [ms(lat["all"], "p50"), ms(lat["all"], "p99"), f"{res['timing']['env_steps_per_s']:.1f}",
            replanning(res), ms(lat.get("server_time_plain_step"), "p50") + " / " + ms(lat.get("server_time_plain_step"), "p99"),
            ms(lat.get("server_time_replan_step"), "p50") + " / " + ms(lat.get("server_time_replan_step"), "p99")]
def row_vector(res):
    if res is None:
        return ["-"] * 5
    lat, o = res["latency_ms"], res["overall"]
    return [f"{res['timing']['env_steps_per_s']:.1f}", ms(lat["all"], "p50") + " / " + ms(lat["all"], "p99"),
            ms(lat.get("server_time_plain_step"), "p99"), replanning(res),
            f"{o['normalized_score_mean']:.1f} ± {o['normalized_score_std_over_episodes'] / max(o['episodes'], 1) ** 0.5:.1f}"]
first = next((load(s, r, k) for r in range(1, repeat + 1) for s in settings for k in ("closed", "vector") if load(s, r, k)), None)
if first is None:
    sys.exit("no results")
c = first["config"]
print(f"{first['env']}, model {first['model']['name']} v{first['model']['version']}; "
      + ("full-length episodes" if c["full_length"] else f"SHORTENED to {c['max_steps']} steps"))
closed = load(settings[0], 1, "closed")
if closed:
    o = closed["config"]["resolved_options"] or {}
    print(f"closed: {closed['config']['episodes']} episodes, {closed['config'].get('concurrent', 1)} at once, unary Act, "
          f"mode {o.get('mode')}, n {o.get('num_samples')}, {o.get('sampler')}-{o.get('sampler_steps')}")
vec = load(settings[0], 1, "vector")
if vec:
    o = vec["config"]["resolved_options"] or {}
    print(f"vector: {vec['config']['episodes']} episodes, ActBatch x{vec['config']['vector']}, "
          f"mode {o.get('mode')}, n {o.get('num_samples')}, {o.get('sampler')}-{o.get('sampler_steps')}")
head = ["setting", "run", "closed p50 ms", "closed p99 ms", "closed env steps/s", "re-planning steps x plans each",
        "server plain p50 / p99 ms", "server re-plan p50 / p99 ms", "vector env steps/s", "vector call p50 / p99 ms",
        "vector server plain p99 ms", "vector re-planning x plans", "vector D4RL score ± s.e."]
rows = [head, ["---"] * len(head)]
for s in settings:
    for r in range(1, repeat + 1):
        rows.append([s, str(r)] + row_closed(load(s, r, "closed")) + row_vector(load(s, r, "vector")))
rows.append(["goal", "", "<= 30", "<= 120", "", "", "p99 <= 0.2", "", ">= 150", "", "<= 0.2", "", ""])
for row in rows:
    print("| " + " | ".join(row) + " |")
EOF
