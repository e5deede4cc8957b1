#!/usr/bin/env bash
# The drive exchange of a real-time 3-DOF run (faraman-at2), in-process and over
# iceoryx2 with plant-sim as a separate process, run back to back with the same binaries;
# prints exchange p50/p99 of both, their ratio, and (over iceoryx2) the CPU the drive
# spent polling per cycle, from plant-sim's "stopped" log line.
#
# usage: bench/exchange.sh [DURATION_S=20] [BIN_DIR=target/release]
# Needs root (SCHED_FIFO, mlockall). The drive watchdog is off (runtime.watchdog_ms = 0)
# and the controller's feedback deadline 1 s: this VM's hypervisor pauses would otherwise
# end runs on FAULT_WATCHDOG or a feedback timeout (rightly).
set -euo pipefail
cd "$(dirname "$0")/.."
duration=${1:-20}
bin=${2:-target/release}
out=out/bench-exchange
mkdir -p "$out"
common=(--preset faraman-at2 --mode realtime --duration-s "$duration"
        --set runtime.watchdog_ms=0 --set runtime.feedback_deadline_ms=1000)
# CTL_CPU / DRIVE_CPU pin the controller's loop (both runs) and plant-sim's serving thread.
drive_pin=()
if [ -n "${CTL_CPU:-}" ]; then common+=(--set runtime.cpu="$CTL_CPU"); fi
if [ -n "${DRIVE_CPU:-}" ]; then drive_pin=(--set runtime.cpu="$DRIVE_CPU"); fi
"$bin/controller" "${common[@]}" --summary-json "$out/in-process.json" \
    > /dev/null 2> "$out/in-process.log"
# plant-sim apart (not --spawn-plant) so that its wake-up margin can be set:
# WAKE_EARLY_US (default: plant-sim's own, 100 µs; older plant-sims have no such option).
prefix="bench-exchange-$$"
wake=()
if [ -n "${WAKE_EARLY_US:-}" ]; then wake=(--wake-early-us "$WAKE_EARLY_US"); fi
RUST_LOG=info NO_COLOR=1 "$bin/plant-sim" --preset faraman-at2 --mode realtime \
    --set runtime.watchdog_ms=0 --service-prefix "$prefix" "${wake[@]}" "${drive_pin[@]}" 2> "$out/iceoryx2.log" &
plant=$!
trap 'kill -INT "$plant" 2>/dev/null || true' EXIT
RUST_LOG=info "$bin/controller" "${common[@]}" --backend iceoryx2 \
    --service-prefix "$prefix" --summary-json "$out/iceoryx2.json" > /dev/null 2>> "$out/iceoryx2.log"
kill -INT "$plant"; wait "$plant" || true
python3 - "$out" <<'PY'
import json, re, sys
out = sys.argv[1]
a = json.load(open(f"{out}/in-process.json"))["timing"]
b = json.load(open(f"{out}/iceoryx2.json"))["timing"]
def row(name, k):
    x, y = a[k], b[k]
    print(f"{name:<22} {x['p50_us']:>9.1f} {y['p50_us']:>9.1f} {y['p50_us']/max(x['p50_us'],1e-9):>6.2f}x"
          f" {x['p99_us']:>9.1f} {y['p99_us']:>9.1f} {y['p99_us']/max(x['p99_us'],1e-9):>6.2f}x")
print(f"{'':<22} {'p50 in-p':>9} {'p50 ipc':>9} {'ratio':>7} {'p99 in-p':>9} {'p99 ipc':>9} {'ratio':>7}  (µs)")
row("exchange", "exchange")
row("wake-up latency", "wake_latency")
print(f"overruns per 10 000: in-process {1e4*a['overruns']/a['cycles']:.1f}, iceoryx2 {1e4*b['overruns']/b['cycles']:.1f}")
log = re.sub(r"\x1b\[[0-9;]*m", "", open(f"{out}/iceoryx2.log").read())
m = re.search(r'poll_us_per_command="?([0-9.]+)', log)
print("drive polling per command:", (m.group(1) + " µs") if m else "not reported by this plant-sim")
PY
