#!/usr/bin/env bash
# Velocity command published -> the first wheel torque that reflects it, at 1 kHz with the real
# daemons on the simulator (`config/velocity-drive.toml`, the tracking law of 6.4 driven by
# velocity commands). Each round starts an instance (`rtdrive run`, realtime, active), lets
# `rtdrive-bench-command` send STEPS velocity steps from rest, each stamped at its publish, and
# read the controller's commands until the first that leaves its smooth course (the law's first
# step toward the new target), then ends the instance. The latency is that command's publish
# stamp minus the step's: the setpoint thread's receipt, the handoff to the cycle and the wait
# for the next cycle. Prints one row per round and the median and range of p50 and p99.
#
#   benches/scripts/command-latency.sh [ROUNDS] [STEPS]
#   (defaults: 3 100; binaries from target/release: cargo build --release --workspace)
set -euo pipefail
cd "$(dirname "$0")/../.."
ROUNDS=${1:-3}
STEPS=${2:-100}
BIN=${RTDRIVE_BIN:-${CARGO_TARGET_DIR:-target}/release}
WORK=$(mktemp -d /tmp/rtdrive-command-latency.XXXXXX)
for b in rtdrive rtdrive-controller rtdrive-plant rtdrive-bench-command; do
    [[ -x $BIN/$b ]] || { echo "$BIN/$b missing: cargo build --release --workspace" >&2; exit 2; }
done
RUN=""
cleanup() { [[ -n $RUN ]] && kill "$RUN" 2>/dev/null; true; }
trap cleanup EXIT

rows=$WORK/rows.jsonl
for round in $(seq 1 "$ROUNDS"); do
    inst="cl$$r$round" dir=$WORK/$round
    mkdir -p "$dir"
    "$BIN/rtdrive" run config/velocity-drive.toml --clock realtime --set duration_s=3600 \
        --out "$dir" --instance "$inst" >/dev/null 2>"$dir/run.log" &
    RUN=$!
    for _ in $(seq 100); do
        "$BIN/rtdrive" status --instance "$inst" --json 2>/dev/null | grep -q '"operating_state":"active"' && break
        sleep 0.1
    done
    "$BIN/rtdrive-bench-command" --instance "$inst" --steps "$STEPS" >"$dir/bench.json" \
        2>"$dir/bench.log" || { echo "round $round failed, see $dir/bench.log" >&2; exit 1; }
    kill -TERM "$RUN"; wait "$RUN" || true; RUN=""
    python3 - "$dir" "$round" <<'PY' | tee -a "$rows"
import json, os, sys
d, rnd = sys.argv[1:3]
b = json.load(open(os.path.join(d, "bench.json")))
c = json.load(open(os.path.join(d, "controller.json")))
row = {"round": int(rnd), **b,
       "wake_p99_us": c["histograms"]["wake_lateness"]["p99"] / 1e3,
       "misses": c["records"].get("deadline_misses", 0)}
print(json.dumps(row))
PY
done
python3 - "$rows" <<'PY'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
for f in ("p50_us", "p90_us", "p99_us", "max_us"):
    v = sorted(r[f] for r in rows if r[f] is not None)
    print(f"{f:>7}: median {statistics.median(v):8.1f} µs (rounds {v[0]:.1f}..{v[-1]:.1f})")
print("steps measured", sum(r["steps"] for r in rows), "given up", sum(r["given_up"] for r in rows),
      "telemetry commands lost", sum(r["telemetry_commands_lost"] for r in rows))
PY
echo "files: $WORK"
