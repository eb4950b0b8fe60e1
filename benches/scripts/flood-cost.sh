#!/usr/bin/env bash
# What a foreign flood costs the real-time threads, measured with the real daemons: rounds that
# run, in alternating order, the same 1 kHz run without and with `rtdrive-bench-flood` sending
# 10 000 goal setpoints and 10 000 poses a second (one publisher each, a foreign node) for the
# whole run. Two pairs per round:
#
#   sim     `config/dynamic-adaptive.toml` on the simulator: the controller's cycle end
#           (wake-up to publish) p99 and p99.99, and its setpoint feed's counts;
#   bridge  `config/dynamixel-tracking.toml` on the DYNAMIXEL bridge against the emulator
#           (`rtdrive-dxl-emu`, 4 Mbps, publishing the true pose at 200 Hz as the one pose source):
#           the bus round trip p50/p99, the controller's cycle end, and the bridge's pose counts.
#
# Interleaved so that the drifts of a shared VM hit both modes alike; the spread of a figure is
# the range over the rounds of one mode. Prints one row per run and, at the end, per pair and
# mode the median and range of each figure.
#
#   benches/scripts/flood-cost.sh [ROUNDS] [SECONDS]
#   (defaults: 5 20; binaries from target/release: cargo build --release --workspace)
set -euo pipefail
cd "$(dirname "$0")/../.."
ROUNDS=${1:-5}
SECONDS_PER_RUN=${2:-20}
RATE=10000
BIN=${RTDRIVE_BIN:-${CARGO_TARGET_DIR:-target}/release}
WORK=$(mktemp -d /tmp/rtdrive-flood-cost.XXXXXX)
for b in rtdrive rtdrive-controller rtdrive-plant rtdrive-dxl-emu rtdrive-bench-flood; do
    [[ -x $BIN/$b ]] || { echo "$BIN/$b missing: cargo build --release --workspace" >&2; exit 2; }
done
cleanup() { [[ -n ${EMU:-} ]] && kill "$EMU" 2>/dev/null; true; }
trap cleanup EXIT

# One run: PAIR MODE ROUND. Starts the flood 1 s into the run (the daemons' services exist by
# then) and lets it end 1 s before the run does.
one_run() {
    local pair=$1 mode=$2 round=$3 dir=$WORK/$3-$1-$2 inst="fc$$$1$3$2" args=()
    mkdir -p "$dir"
    if [[ $pair == sim ]]; then
        args=(config/dynamic-adaptive.toml)
    else
        "$BIN/rtdrive-dxl-emu" --scenario config/dynamixel-tracking.toml --baud 4000000 \
            --pose-instance "$inst" >"$dir/emu.out" 2>"$dir/emu.log" &
        EMU=$!
        local pty=""
        for _ in $(seq 50); do
            pty=$(head -n1 "$dir/emu.out" 2>/dev/null || true)
            [[ $pty == /dev/* ]] && break
            sleep 0.1
        done
        [[ $pty == /dev/* ]] || { echo "the emulator printed no pty, see $dir/emu.log" >&2; exit 1; }
        args=(config/dynamixel-tracking.toml --service config/robot-dynamixel.toml
            --service-set "plant.dynamixel.port=\"$pty\"" --service-set plant.dynamixel.baud=4000000
            --service-set 'plant.dynamixel.start_pose=[0,-1.1,0]'
            --service-set 'plant.dynamixel.pose_source="rtdrive-dxl-emu"'
            --service-set plant.dynamixel.reply_timeout_us=20000
            --service-set plant.dynamixel.max_missed_periods=200)
    fi
    local flood=""
    if [[ $mode == flood ]]; then
        (sleep 1; exec "$BIN/rtdrive-bench-flood" --instance "$inst" --rate $RATE \
            --seconds $((SECONDS_PER_RUN - 2)) --setpoints 1 --poses 1 \
            --pose 5,5,0) >"$dir/flood.json" 2>"$dir/flood.log" &
        flood=$!
    fi
    "$BIN/rtdrive" run "${args[@]}" --clock realtime --set rate_hz=1000 \
        --set duration_s="$SECONDS_PER_RUN" --out "$dir" --instance "$inst" >/dev/null 2>"$dir/run.log" \
        || { echo "round $round $pair $mode failed, see $dir/run.log" >&2; exit 1; }
    [[ -n $flood ]] && { wait "$flood" || { echo "the flood failed, see $dir/flood.log" >&2; exit 1; }; }
    if [[ $pair == bridge ]]; then kill "$EMU" 2>/dev/null || true; wait "$EMU" 2>/dev/null || true; EMU=""; fi
    python3 - "$dir" "$pair" "$mode" "$round" <<'PY'
import json, os, sys
d, pair, mode, rnd = sys.argv[1:5]
c = json.load(open(os.path.join(d, "controller.json")))
p = json.load(open(os.path.join(d, "plant.json")))
ce = c["histograms"]["cycle_end"]
bus = p.get("histograms", {}).get("bus_rtt") or {}
fl = json.load(open(os.path.join(d, "flood.json"))) if mode == "flood" else {}
st = c.get("setpoint_thread") or {}
feed = st.get("feed", {})
pose = (p.get("pose") or {})
row = {
    "round": int(rnd), "pair": pair, "mode": mode,
    "cycle_end_p99_us": ce["p99"] / 1e3, "cycle_end_p9999_us": ce["p9999"] / 1e3,
    "bus_rtt_p50_us": bus.get("p50", 0) / 1e3, "bus_rtt_p99_us": bus.get("p99", 0) / 1e3,
    "misses": c["records"].get("deadline_misses", 0),
    "flood_setpoints_hz": fl.get("setpoint_rate_hz", 0), "flood_poses_hz": fl.get("pose_rate_hz", 0),
    "setpoints_received": feed.get("received", 0), "targets_taken": feed.get("targets_taken", 0),
    "flood_seconds": st.get("flood_seconds", 0),
    "poses_foreign": pose.get("foreign", 0), "poses_overwritten": pose.get("overwritten", 0),
    "poses_accepted": pose.get("accepted", 0),
    "watchdog_trips": p["counters"].get("watchdog_trips", 0),
}
print(json.dumps(row))
PY
}

rows=$WORK/rows.jsonl
for round in $(seq 1 "$ROUNDS"); do
    if (( round % 2 )); then modes="quiet flood"; else modes="flood quiet"; fi
    for pair in sim bridge; do
        for mode in $modes; do
            one_run "$pair" "$mode" "$round" | tee -a "$rows"
        done
    done
done
python3 - "$rows" <<'PY'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
figures = ["cycle_end_p99_us", "cycle_end_p9999_us", "bus_rtt_p50_us", "bus_rtt_p99_us"]
print(f"{'pair':<7} {'mode':<6} " + " ".join(f"{f:>28}" for f in figures))
for pair in ("sim", "bridge"):
    for mode in ("quiet", "flood"):
        rs = [r for r in rows if r["pair"] == pair and r["mode"] == mode]
        if not rs:
            continue
        cells = []
        for f in figures:
            v = sorted(r[f] for r in rs)
            cells.append(f"{statistics.median(v):8.1f} ({v[0]:7.1f}..{v[-1]:7.1f})")
        print(f"{pair:<7} {mode:<6} " + " ".join(f"{c:>28}" for c in cells))
PY
echo "files: $WORK"
