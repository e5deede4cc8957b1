#!/usr/bin/env bash
# A 1 kHz real-time run of the default preset, recorded, then read back to prove that
# every cycle is in the file exactly once. Default 600 s (600 000 cycles).
#
# usage: scripts/soak-record.sh [DURATION_S] [OUT_DIR] [CONTROLLER ARGS...]
#
# The drive watchdog is off for the soak (runtime.watchdog_ms = 0): the soak proves the
# recorder, and on a VM without a real-time kernel the hypervisor pauses everything for
# 100-200 ms now and then, which a 50 ms watchdog rightly answers by stopping the run.
set -euo pipefail
cd "$(dirname "$0")/.."
duration=${1:-600}
out=${2:-out/soak}
mkdir -p "$out"
cargo build --release -p controller
./target/release/controller --mode realtime --duration-s "$duration" \
    --record "$out/soak.csv" --summary-json "$out/soak.json" \
    --set runtime.watchdog_ms=0 "${@:3}"
python3 scripts/check_recording.py "$out/soak.csv" "$out/soak.json"
python3 - "$out/soak.json" <<'PY'
import json, sys
t = json.load(open(sys.argv[1]))["timing"]
w = t["wake_latency"]
print(f"timing: {t['cycles']} cycles, {t['overruns']} overruns ({t['overruns_per_10k']:.2f} per 10k), "
      f"wake-up latency p50 {w['p50_us']} µs, p99 {w['p99_us']} µs, p99.9 {w['p999_us']} µs, max {w['max_us']} µs")
PY
