#!/usr/bin/env bash
# The real-time loop's timing with monitors on its state stream against none, in one
# session: the 3-DOF arm (faraman-at2) over iceoryx2, plant-sim apart, run N_MONITORS=0
# then 3 (`tdcctl watch --interval-ms ${MONITOR_INTERVAL_MS:-0}`: 0 reads every sample), back to back with the same
# binaries; prints compute and exchange p50/p99 and overruns of both.
#
# usage: bench/state-stream.sh [DURATION_S=20] [BIN_DIR=target/release]
# MONITOR=foxglove runs three Foxglove bridges (`tdcctl foxglove`, every sample) as
# the monitors instead of `tdcctl watch`, each with a WebSocket client subscribed to
# /tdc/state (bench/ws_subscribe.py, in a venv made at target/bench-venv with the
# `websockets` package), so that every sample is encoded and sent.
# PIN=1 pins as a deployment would: the controller's loop to CPU 1, plant-sim's to
# CPU 0, the monitors (taskset) to CPU 1 beside the loop, which they cannot preempt
# (SCHED_FIFO against their SCHED_OTHER), instead of letting the scheduler spread all.
# Needs root (SCHED_FIFO, mlockall). The drive watchdog is off and the feedback
# deadline 1 s, as in bench-exchange.sh: this VM's pauses would end a run otherwise.
set -euo pipefail
cd "$(dirname "$0")/.."
duration=${1:-20}
bin=${2:-target/release}
out=out/bench-state-stream
mkdir -p "$out"
pids=() clients=()
if [ "${MONITOR:-watch}" = foxglove ]; then
    venv=target/bench-venv
    [ -x "$venv/bin/python" ] || python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check websockets==15.0.1
fi
pin_ctl=() pin_plant=() pin_mon=()
if [ "${PIN:-0}" = 1 ]; then
    pin_ctl=(--set runtime.cpu=1) pin_plant=(--set runtime.cpu=0) pin_mon=(taskset -c 1)
fi
trap 'kill -INT "${pids[@]}" 2>/dev/null || true' EXIT
for monitors in 0 3; do
    prefix="bench-stream-$$-$monitors"
    RUST_LOG=info NO_COLOR=1 "$bin/plant-sim" --preset faraman-at2 --mode realtime \
        --set runtime.watchdog_ms=0 "${pin_plant[@]}" --service-prefix "$prefix" 2> "$out/plant-$monitors.log" &
    plant=$!
    pids=("$plant")
    "$bin/controller" --preset faraman-at2 --mode realtime --duration-s "$duration" \
        --set runtime.watchdog_ms=0 --set runtime.feedback_deadline_ms=1000 "${pin_ctl[@]}" \
        --backend iceoryx2 --service-prefix "$prefix" \
        --summary-json "$out/monitors-$monitors.json" > /dev/null 2> "$out/controller-$monitors.log" &
    ctl=$!
    sleep 1
    for k in $(seq "$monitors"); do
        if [ "${MONITOR:-watch}" = foxglove ]; then
            # The Foxglove bridge, every sample, and a client subscribed to it.
            port=$((18765 + k))
            "${pin_mon[@]}" "$bin/tdcctl" --service-prefix "$prefix" foxglove --port "$port" \
                --rate-hz 0 --idle-s 3 2>> "$out/monitors-$monitors.log" &
            pids+=("$!")
            "${pin_mon[@]}" "$venv/bin/python" bench/ws_subscribe.py "ws://127.0.0.1:$port" \
                --seconds "$((duration + 10))" >> "$out/clients-$monitors.log" 2>&1 &
            clients+=("$!")
        else
            "${pin_mon[@]}" "$bin/tdcctl" --service-prefix "$prefix" --json watch \
                --interval-ms "${MONITOR_INTERVAL_MS:-0}" --idle-s 3 \
                > /dev/null 2>> "$out/monitors-$monitors.log" &
        fi
        pids+=("$!")
    done
    wait "$ctl"
    kill -INT "$plant"; wait "$plant" || true
    for p in "${pids[@]:1}"; do wait "$p" || true; done
    for p in "${clients[@]}"; do wait "$p" || true; done
    clients=()
done
[ -f "$out/clients-3.log" ] && cat "$out/clients-3.log" && rm -f "$out/clients-3.log"
python3 - "$out" <<'PY'
import json, sys
out = sys.argv[1]
a = json.load(open(f"{out}/monitors-0.json"))["timing"]
b = json.load(open(f"{out}/monitors-3.json"))["timing"]
print(f"{'':22}{'p50 none':>10}{'p50 three':>11}{'p99 none':>10}{'p99 three':>11}{'p99 ratio':>11}  (µs)")
for k in ("compute", "exchange", "wake_latency"):
    x, y = a[k], b[k]
    print(f"{k:22}{x['p50_us']:>10.1f}{y['p50_us']:>11.1f}{x['p99_us']:>10.1f}{y['p99_us']:>11.1f}{y['p99_us'] / max(x['p99_us'], 1e-9):>10.2f}x")
print(f"overruns per 10 000: none {1e4 * a['overruns'] / max(a['cycles'], 1):.1f}, three {1e4 * b['overruns'] / max(b['cycles'], 1):.1f}")
PY
