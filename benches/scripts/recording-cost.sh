#!/usr/bin/env bash
# The cost of recording, measured with the real daemons: rounds of `rtdrive run` at RATE Hz,
# alternating without and with `--record`, SECONDS each (interleaved, so that drifts of a shared
# VM hit both modes alike). Per round it prints the controller's wake-up lateness and the
# plant's end-to-end latency (p50/p90, µs), the CPU time of the controller's recording thread
# (`rec_cpu_s`) and of its main non-RT thread (`main_cpu_s`: histograms, CSV, status), the
# recording's size, every drop counter, and the controller's `[record] sync_on_flush` syncs and
# the time its recording thread waited in them.
#
#   benches/scripts/recording-cost.sh [RATE] [SECONDS] [ROUNDS] [SCENARIO]
#   (defaults: 10000 5 6 config/dynamic-adaptive.toml; binaries from target/release)
#   RTDRIVE_MODES="on sync": the modes each round runs, in turn (default "off on"): `off` no
#   recording, `on` --record, `sync` --record with record.sync_on_flush = true.
set -euo pipefail
cd "$(dirname "$0")/../.."
RATE=${1:-10000}
SECONDS_PER_ROUND=${2:-5}
ROUNDS=${3:-6}
SCENARIO=${4:-config/dynamic-adaptive.toml}
BIN=${RTDRIVE_BIN:-${CARGO_TARGET_DIR:-target}/release}
WORK=$(mktemp -d /tmp/rtdrive-recording-cost.XXXXXX)
MODES=${RTDRIVE_MODES:-off on}
REVERSED=$(tr ' ' '\n' <<<"$MODES" | tac | tr '\n' ' ')
printf '%-5s %-6s %9s %9s %9s %9s %11s %11s %10s %11s %7s %6s %8s\n' round mode wake_p50 wake_p90 e2e_p50 e2e_p90 rec_cpu_s main_cpu_s mcap_MB MB_per_min drops syncs sync_s
for round in $(seq 1 "$ROUNDS"); do
    # Alternate which mode goes first, too.
    if (( round % 2 )); then modes=$MODES; else modes=$REVERSED; fi
    for mode in $modes; do
        dir=$WORK/$round-$mode
        extra=()
        [[ $mode == on ]] && extra=(--record "$dir/run.mcap")
        [[ $mode == sync ]] && extra=(--record "$dir/run.mcap" --service-set record.sync_on_flush=true)
        "$BIN/rtdrive" run "$SCENARIO" --clock realtime --set rate_hz="$RATE" \
            --set duration_s="$SECONDS_PER_ROUND" --out "$dir" --instance "rc$$" \
            --service-set ipc.root_path=/tmp/rtdrive-rc$$/ ${RTDRIVE_SERVICE_SET:+--service-set "$RTDRIVE_SERVICE_SET"} "${extra[@]}" >/dev/null 2>"$dir.log" \
            || { echo "round $round $mode failed, see $dir.log"; exit 1; }
        python3 - "$dir" "$mode" "$round" "$SECONDS_PER_ROUND" <<'PY'
import json, os, sys
d, mode, rnd, secs = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
c = json.load(open(os.path.join(d, "controller.json")))
p = json.load(open(os.path.join(d, "plant.json")))
w, e = c["histograms"]["wake_lateness"], p["histograms"]["e2e"]
rec = c.get("recording") or {}
size = os.path.getsize(os.path.join(d, "run.mcap")) if mode != "off" else 0
drops = (c["records"].get("dropped_records", 0) + rec.get("dropped_cycle_logs", 0)
         + p["counters"].get("dropped_records", 0) + p["counters"].get("dropped_events", 0)
         + ((p.get("recording") or {}).get("dropped_cycle_logs", 0)))
print(f"{rnd:<5} {mode:<6} {w['p50']/1e3:9.1f} {w['p90']/1e3:9.1f} {e['p50']/1e3:9.1f} "
      f"{e['p90']/1e3:9.1f} {rec.get('thread_cpu_s') or 0:11.3f} {c.get('main_thread_cpu_s') or 0:11.3f} "
      f"{size/1e6:10.2f} "
      f"{size/1e6*60/secs:11.1f} {drops:7d} {rec.get('flush_syncs', 0):6d} "
      f"{rec.get('flush_sync_s', 0.0):8.4f}")
PY
    done
done
echo "files: $WORK"
