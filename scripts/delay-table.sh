#!/usr/bin/env bash
# The loop-delay table of docs/scenarios.md (SPEC §7.1): final error and peak torques of 6.2
# (config/dynamic-adaptive.toml) and 6.4 (config/tracking-bounded-torque.toml) against the loop
# delay, at 1 kHz and 200 Hz, each cell one `rtdrive sim ... --json` run. Prints a Markdown table
# and, for every run, the exact command on stderr.
#
#   scripts/delay-table.sh                 # uses target/release/rtdrive (or target/debug/rtdrive)
#   RTDRIVE=/path/to/rtdrive scripts/delay-table.sh
#
# Needs jq. A diverged run (exit 1) is a result: its row says when it diverged.
set -euo pipefail
cd "$(dirname "$0")/.."

rtdrive=${RTDRIVE:-}
if [[ -z $rtdrive ]]; then
    for b in target/release/rtdrive target/debug/rtdrive; do
        if [[ -x $b ]]; then rtdrive=$b; break; fi
    done
fi
[[ -n $rtdrive && -x $rtdrive ]] || { echo "error: no rtdrive binary; cargo build --release -p rtdrive, or set RTDRIVE" >&2; exit 2; }
command -v jq >/dev/null || { echo "error: this script needs jq" >&2; exit 2; }

echo "| paper | rate | delay d | d in periods | final error | peak τ_v | peak τ_ω | outcome |"
echo "|---|---|---|---|---|---|---|---|"
for case in "6.2 config/dynamic-adaptive.toml" "6.4 config/tracking-bounded-torque.toml"; do
    read -r paper file <<<"$case"
    for rate in 1000 200; do
        period_us=$((1000000 / rate))
        for d in 0 15 50 250 "$period_us" "$((2 * period_us))"; do
            cmd=("$rtdrive" sim "$file" --set "loop.delay_us=$d" --set "rate_hz=$rate" --json)
            echo "${cmd[*]}" >&2
            json=$("${cmd[@]}" 2>/dev/null) || true
            [[ -n $json ]] || { echo "error: no JSON from: ${cmd[*]}" >&2; exit 1; }
            jq -r --arg paper "$paper" --argjson rate "$rate" --argjson d "$d" --argjson p "$period_us" '
                def g: if . == null then "–" else (. * 10000 | round / 10000 | tostring) end;
                def e: if . == null then "–" elif . == 0 then "0"
                       else (. | log10 | floor) as $x | (. / pow(10; $x) * 1000 | round / 1000 | tostring) + "e" + ($x | tostring) end;
                "| \($paper) | \($rate) Hz | \($d) µs | \($d / $p * 1000 | round / 1000) | \(.final_error | e) | "
                + "\(.max_abs.tau_v | e) | \(.max_abs.tau_omega | e) | "
                + (if .diverged_at == null then "converges (\(.duration_s) s)"
                   else "**diverged at \(.diverged_at | g) s**" end) + " |"
            ' <<<"$json"
        done
    done
done
