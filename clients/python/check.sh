#!/usr/bin/env bash
# The Python client example (clients/python/tdc_client.py, the `iceoryx2` PyPI package)
# against the real processes: plant-sim and `controller --serve` on the 3-DOF arm over
# iceoryx2 in real time, on a prefix of its own. Checks that the client reads the state
# stream, that a small move (from where the joints are) succeeds and ends where it was
# sent, that a move out of the envelope is refused with its reason, that the controller
# stops on SIGINT with 130, and that nothing of the prefix is left in /dev/shm or
# /tmp/iceoryx2 afterwards.
#
# usage: clients/python/check.sh [PYTHON=target/ci-venv/bin/python] [BIN_DIR=target/release]
# PYTHON must have iceoryx2==0.10.0 installed. Needs root like every real-time run
# (SCHED_FIFO, mlockall). The drive watchdog is off and the feedback deadline 1 s, as in
# bench/exchange.sh: a pause of this shared VM must not fail a client check.
set -euo pipefail
cd "$(dirname "$0")/../.."
py=${1:-target/ci-venv/bin/python}
bin=${2:-target/release}
client=clients/python/tdc_client.py
prefix="pyci-$$"
logs=$(mktemp -d "${TMPDIR:-/tmp}/check-python-client.XXXXXX")
plant=""
ctl=""

ok() { echo "ok: $*"; }
fail() {
    echo "FAIL: $*" >&2
    exit 1
}

# Any exit path: stop what still runs (SIGINT, then SIGKILL after 5 s), show the logs
# of a failed run, and remove what a killed process left of the prefix.
cleanup() {
    local rc=$? killed=0 pid
    trap - EXIT INT TERM
    for pid in $ctl $plant; do
        if kill -0 "$pid" 2>/dev/null; then
            kill -INT "$pid" 2>/dev/null || true
            for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
            if kill -0 "$pid" 2>/dev/null; then
                kill -KILL "$pid" 2>/dev/null || true
                killed=1
            fi
            wait "$pid" 2>/dev/null || true
        fi
    done
    if [ "$rc" -ne 0 ]; then
        for f in "$logs"/*; do
            [ -s "$f" ] || continue
            echo "--- $f (last 20 lines)" >&2
            tail -n 20 "$f" >&2
        done
    fi
    if [ "$rc" -ne 0 ] || [ "$killed" -ne 0 ]; then
        rm -f /dev/shm/"tdc_${prefix}_"*
        find /tmp/iceoryx2 -name "tdc_${prefix}_*" -delete 2>/dev/null || true
    fi
    rm -rf "$logs"
    exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

leftovers() {
    find /dev/shm /tmp/iceoryx2 -name "tdc_${prefix}_*" 2>/dev/null || true
}

for exe in "$bin/controller" "$bin/plant-sim" "$bin/tdcctl"; do
    [ -x "$exe" ] || fail "$exe: not built (cargo build --release --workspace --bins)"
done
"$py" -c 'import iceoryx2' 2>/dev/null \
    || fail "$py: no iceoryx2 package (pip install iceoryx2==0.10.0)"
[ -z "$(leftovers)" ] || fail "files of prefix $prefix exist before the run"

# The pair, apart (as in production): the drive first, then the serving controller.
timing=(--set runtime.watchdog_ms=0)
RUST_LOG=info NO_COLOR=1 "$bin/plant-sim" --preset faraman-at2 --mode realtime \
    "${timing[@]}" --service-prefix "$prefix" > "$logs/plant-sim.log" 2>&1 &
plant=$!
RUST_LOG=info NO_COLOR=1 "$bin/controller" --preset faraman-at2 --mode realtime \
    "${timing[@]}" --set runtime.feedback_deadline_ms=1000 \
    --serve --backend iceoryx2 --service-prefix "$prefix" > "$logs/controller.log" 2>&1 &
ctl=$!

# Serving once its state stream answers (the handshake takes milliseconds).
up=""
for _ in $(seq 50); do
    kill -0 "$ctl" 2>/dev/null || fail "the controller exited during start-up"
    if "$bin/tdcctl" --service-prefix "$prefix" --json status > "$logs/status.json" 2>/dev/null
    then
        up=1
        break
    fi
    sleep 0.2
done
[ -n "$up" ] || fail "tdcctl status: no state on prefix $prefix within 10 s"
ok "controller serving on prefix $prefix (tdcctl status)"

# A small move from where the joints are (the reference): +0.02 rad on each, inside
# the preset's envelope (home ± 0.35 rad, 0.44 rad/s, the built-in trajectory's bounds).
target=$("$py" - "$logs/status.json" <<'EOF'
import json, sys
s = json.load(open(sys.argv[1]))
assert s["state"] == "enabled", s["state"]
print(",".join(f"{j['reference'] + 0.02:.6f}" for j in s["joints"]))
EOF
)
rc=0
"$py" "$client" --service-prefix "$prefix" --watch-s 1.0 --move-to "$target" \
    --duration-s 1.5 --json > "$logs/move.json" 2> "$logs/move.err" || rc=$?
[ "$rc" -eq 0 ] || fail "tdc_client.py --move-to $target: exit $rc, not 0: $(cat "$logs/move.err")"
"$py" - "$logs/move.json" "$target" <<'EOF' || fail "the client's report of the move"
import json, sys
r = json.loads(open(sys.argv[1]).read())
target = [float(x) for x in sys.argv[2].split(",")]
results = [x["result"] for x in r["responses"]]
assert results == ["accepted", "succeeded"], results
assert all(x["goal"] == r["goal"] for x in r["responses"]), r["responses"]
# 1 s of watching and 1.5 s of moving at 1 kHz: well over a thousand samples.
assert r["samples"] > 1000, r["samples"]
s = r["state"]
assert s["state"] == "enabled" and s["axes"] == 3, s
names = [j["name"] for j in s["joints"]]
assert names == ["waist", "shoulder", "elbow"], names
# succeeded: every joint within its goal tolerance (5 mrad here) of the target.
worst = max(abs(j["position"] - q) for j, q in zip(s["joints"], target))
assert worst < 5e-3, worst
print(f"ok: move to {sys.argv[2]} (goal {r['goal']}): accepted, succeeded; "
      f"{r['samples']} samples, {r['lost']} lost; at the end {worst:.1e} rad from the "
      "target at most")
EOF

# Out of the envelope: refused, with the reason, exit 1.
rc=0
"$py" "$client" --service-prefix "$prefix" --watch-s 0.1 --move-to "1.0,${target#*,}" \
    --json > "$logs/refused.json" 2> "$logs/refused.err" || rc=$?
[ "$rc" -eq 1 ] || fail "tdc_client.py --move-to 1.0,…: exit $rc, not 1 (refused)"
"$py" - "$logs/refused.json" <<'EOF' || fail "the client's report of the refused move"
import json, sys
r = json.loads(open(sys.argv[1]).read())
[x] = r["responses"]
assert x["result"] == "refused" and "waist" in x["reason"], x
print(f"ok: move of the waist to 1.0 rad refused: {x['reason']}")
EOF

# A controlled stop: SIGINT, exit 130; then the drive.
kill -INT "$ctl"
rc=0
wait "$ctl" || rc=$?
ctl=""
[ "$rc" -eq 130 ] || fail "controller: exit $rc on SIGINT, not 130"
ok "controller stopped on SIGINT (exit 130)"
kill -INT "$plant"
rc=0
wait "$plant" || rc=$?
plant=""
[ "$rc" -eq 0 ] || [ "$rc" -eq 130 ] || fail "plant-sim: exit $rc on SIGINT"
ok "plant-sim stopped on SIGINT (exit $rc)"

left=$(leftovers)
[ -z "$left" ] || fail "left behind of prefix $prefix: $left"
ok "nothing of prefix $prefix left in /dev/shm or /tmp/iceoryx2"
