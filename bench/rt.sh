#!/usr/bin/env bash
# The controller's 1 kHz real-time loop beside cyclictest (Debian's rt-tests): the same
# period, the same SCHED_FIFO priority, pinned to the same CPU, run at the same time for
# the same duration, with both wake-up latency distributions printed side by side.
# cyclictest measures what the operating system gives a thread that does nothing; the
# difference is what the service adds.
#
# usage: bench/rt.sh [DURATION_S=60] [CPU=1] [PRIORITY=80] [CONTROLLER ARGS...]
#   e.g. bench/rt.sh 60 none 80 --backend iceoryx2 --spawn-plant
# Needs root (SCHED_FIFO, mlockall) and cyclictest (apt-get install rt-tests).
# The drive watchdog is off (runtime.watchdog_ms = 0, passed on to a spawned plant-sim):
# this measures timing, and a hypervisor pause longer than the watchdog would otherwise
# end the run (rightly, beside a real drive) before the distribution is complete.
set -euo pipefail
cd "$(dirname "$0")/.."
duration=${1:-60}
cpu=${2:-1}
prio=${3:-80}
out=out/bench-rt
mkdir -p "$out"
if ! command -v cyclictest >/dev/null; then
    echo "cyclictest not found: apt-get install rt-tests" >&2
    exit 2
fi
cargo build --release -p controller

# CPU "none": no pinning (with --spawn-plant a pinned plant-sim would share the
# controller's CPU at the same priority, and the two would wait out each other's spin).
pin_ct=(); pin_ctl=()
if [ "$cpu" != none ]; then
    pin_ct=(-a "$cpu"); pin_ctl=(--set runtime.cpu="$cpu")
fi
cyclictest -m -p "$prio" -i 1000 -t 1 "${pin_ct[@]}" -D "$duration" -h 5000 -q \
    > "$out/cyclictest.txt" &
ct=$!
./target/release/controller --mode realtime --duration-s "$duration" \
    --set runtime.priority="$prio" --set runtime.watchdog_ms=0 "${pin_ctl[@]}" \
    --summary-json "$out/controller.json" "${@:4}" > "$out/controller.txt"
wait "$ct"

python3 - "$out/cyclictest.txt" "$out/controller.json" "$cpu" <<'PY'
import json, sys

def quantiles(hist, total, overflow, maximum):
    """hist: {µs: count}; returns p50, p99, p99.9 (bin upper edge, µs)."""
    out = []
    for q in (0.50, 0.99, 0.999):
        rank, seen, val = q * total, 0, maximum
        for us in sorted(hist):
            seen += hist[us]
            if seen >= rank:
                val = min(us + 1, maximum)
                break
        out.append(val)
    return out

# cyclictest -h: "000123 000045" lines (µs, count), then "# Max Latencies: 00123" etc.
ct_hist, ct_max, ct_over = {}, 0, 0
for line in open(sys.argv[1]):
    parts = line.split()
    if len(parts) == 2 and parts[0].isdigit():
        if int(parts[1]):
            ct_hist[int(parts[0])] = int(parts[1])
    elif line.startswith("# Max Latencies"):
        ct_max = int(parts[-1])
    elif line.startswith("# Histogram Overflows"):
        ct_over = int(parts[-1])
ct_total = sum(ct_hist.values()) + ct_over

t = json.load(open(sys.argv[2]))["timing"]
c_hist = {us: n for us, n in t["wake_latency_histogram_us"]}
c_over = t["wake_latency_overflow"]
c_total = sum(c_hist.values()) + c_over
c_max = t["wake_latency"]["max_us"]

def late(hist, over, limit):
    return sum(n for us, n in hist.items() if us >= limit) + over

rows = []
ct_q = quantiles(ct_hist, ct_total, ct_over, ct_max)
c_q = quantiles(c_hist, c_total, c_over, c_max)
print(f"wake-up latency at 1 kHz, SCHED_FIFO, CPU {sys.argv[3]}, run side by side: {ct_total} / {c_total} cycles")
print(f"{'':28}{'cyclictest':>14}{'controller':>14}{'ratio':>9}")
for name, a, b in zip(("p50 µs", "p99 µs", "p99.9 µs"), ct_q, c_q):
    print(f"{name:28}{a:>14.1f}{b:>14.1f}{(b / a if a else float('nan')):>9.2f}")
print(f"{'max µs':28}{ct_max:>14.1f}{c_max:>14.1f}{(c_max / ct_max if ct_max else float('nan')):>9.2f}")
for limit in (100, 500, 1000):
    a = late(ct_hist, ct_over, limit) * 1e4 / max(ct_total, 1)
    b = late(c_hist, c_over, limit) * 1e4 / max(c_total, 1)
    print(f"{'late ≥ ' + str(limit) + ' µs per 10k':28}{a:>14.2f}{b:>14.2f}{(b / a if a else float('nan')):>9.2f}")
print(f"{'controller overruns per 10k':28}{'':>14}{t['overruns_per_10k']:>14.2f}")
print(f"controller compute p99 {t['compute']['p99_us']} µs, exchange p99 {t['exchange']['p99_us']} µs")
print()
print("distribution (µs bin: cyclictest count, controller count), bins with any sample up to 200 µs:")
for us in sorted(set(ct_hist) | set(c_hist)):
    if us <= 200:
        print(f"  {us:4d}: {ct_hist.get(us, 0):8d} {c_hist.get(us, 0):8d}")
PY
