#!/usr/bin/env bash
# The live check of ecat-drive against an emulated CiA 402 drive (docs/ethercat.md), by
# hand, as root: KickCAT's network_simulator with its ecat402-drive SubDevice on a veth
# pair in the network namespace "ecat". KickCAT is a test partner, not part of the
# project: build it yourself and point this script at it.
#
#   KICKCAT_SIM=/path/to/network_simulator KICKCAT_ESI=/path/to/ecat402-drive.xml \
#       ecat-drive/live-check/run.sh [OUT_DIR] [RUNS]
#
# It runs, each against a fresh emulated bus (the motor at 0):
#   1. ecat-drive with a wrong product code: refused at start, naming the axis;
#   2. a controller whose encoder differs: refused at the handshake, naming the field;
#   3. RUNS times 10 s of TDCGE in real time on the emulated motor, and RUNS times the
#      same over plant-sim (the ecat-motor preset's model of the same axis);
#   4. through ecat-drive/live-check/ecat_wire.py: a drive fault (the statusword reads FAULT, 0x603F
#      0x2310) and a wire break (every frame dropped), 1.5 s into a run; the wire prints
#      the reaction it sees on the MainDevice's frames;
#   5. with the SubDevice's SM watchdog at 100 ms (the preset's, read back at start):
#      three 4 s sessions 1 s apart, the first 1 s after start-up, on one bus
#      (ecat-drive idles it between them);
#   6. a power cycle of the emulated drive (its simulator killed and started again, the
#      motor back at 0), once between sessions and once 1.5 s into a run: ecat-drive
#      brings the bus up again once the SubDevice answers, and the next run tracks;
#   7. three emulated drives on one bus (ecat-motor's axis three times, bus positions 0
#      to 2): 10 s of TDCGE on all three;
#   8. RUNS times 10 s of TDCGE with distributed clocks (SYNC0 at 1 ms, the controller's
#      deadlines 0.5 ms before each): the clocks set to this host's, SYNC0 read back,
#      every command frame timed against its SYNC0; then the three drives of step 7
#      with distributed clocks;
#   9. KickCAT's own wire break (its break/heal control channel, driven by
#      ecat-drive/live-check/kickcat_link.py) between the first and the second of the three drives,
#      1.5 s into a run; a handshake while the wire is broken; the wire healed, and a
#      serving controller moves the three motors home on the whole bus. ecat-drive/live-check/ecat_wire.py, in front, prints the working counter
#      the MainDevice got back and the reaction it sent.
# Everything lands in OUT_DIR (default target/ecat-live): logs, recordings, summaries
# and report.md. Needs ip (iproute2) and python3; the binaries are built first.
set -euo pipefail
cd "$(dirname "$0")/../.."
: "${KICKCAT_SIM:?set KICKCAT_SIM to KickCAT's network_simulator}"
: "${KICKCAT_ESI:?set KICKCAT_ESI to KickCAT's simulation/slave_configs/ecat402-drive.xml}"
out=${1:-target/ecat-live}
runs=${2:-5}
mkdir -p "$out"
out=$(cd "$out" && pwd)
cargo build --release --workspace --bins
bin=$PWD/target/release
ns=ecat
prefix=ecatlive

# The emulated motor as the ecat-motor preset describes it: J = 0.01 kg·m², b = 0.02
# N·m·s/rad, rated torque 0.5 N·m, 2^20 increments per revolution. KickCAT integrates
# accel = (raw torque - friction·v) / inertia in increments per frame, so with
# K = 2^20/(2π) increments per rad: inertia = 1000·J/(T_rated·K), friction = inertia·b/J.
python3 - "$KICKCAT_ESI" > "$out/motor.json" <<'EOF'
import json, math, sys
J, b, rated = 0.01, 0.02, 0.5
K = 2**20 / (2 * math.pi)
inertia = 1000 * J / (rated * K)
print(json.dumps({"esi": sys.argv[1], "ds402_motor": True, "motor_cycle_ms": 1.0,
                  "motor_inertia": inertia, "motor_friction": inertia * b / J,
                  "motor_torque_scale": 1.0}, indent=2))
EOF

pids=()
down() {
    for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
    pids=()
    # Whatever else still runs in the namespace (a simulator restarted by a power
    # cycle): deleting it would leave the process running, busy, outside any bus.
    for p in $(ip netns pids $ns 2>/dev/null); do kill "$p" 2>/dev/null || true; done
    sleep 0.3
    ip netns del $ns 2>/dev/null || true
}
trap down EXIT

# up direct|wire: the emulated bus, ecm0 straight to the simulator, or through the wire.
up() {
    down
    ip netns add $ns
    if [ "$1" = direct ]; then
        ip -n $ns link add ecm0 type veth peer name ecs0
        links="lo ecm0 ecs0"
    else
        ip -n $ns link add ecm0 type veth peer name ecm1
        ip -n $ns link add ecs1 type veth peer name ecs0
        links="lo ecm0 ecm1 ecs0 ecs1"
    fi
    for l in $links; do ip -n $ns link set "$l" up; done
    ip netns exec $ns "$KICKCAT_SIM" -i ecs0 -s "$out/motor.json" > "$out/sim.log" 2>&1 &
    sim=$!
    pids+=($sim)
    if [ "$1" = wire ]; then
        ip netns exec $ns python3 ecat-drive/live-check/ecat_wire.py ecm1 ecs1 > "$out/wire-$2.log" 2>&1 &
        wire=$!
        pids+=($wire)
    fi
    sleep 1
}

# drive NAME [ARGS]: ecat-drive serving on the prefix, until it says so.
drive() {
    local name=$1
    shift
    ip netns exec $ns "$bin/ecat-drive" --preset ecat-motor \
        --set runtime.service_prefix=$prefix "$@" > "$out/$name.drive.log" 2>&1 &
    pids+=($!)
    for _ in $(seq 100); do
        grep -q "serving" "$out/$name.drive.log" && return 0
        sleep 0.1
    done
    echo "ecat-drive did not come up:" >&2
    cat "$out/$name.drive.log" >&2
    return 1
}

# control NAME [ARGS]: one 10 s run of the controller on $preset, recorded.
preset=(--preset ecat-motor)
control() {
    local name=$1
    shift
    "$bin/controller" "${preset[@]}" --set runtime.service_prefix=$prefix \
        --set runtime.allow_degraded=true --record "$out/$name.csv" \
        --summary-json "$out/$name.json" "$@" > "$out/$name.log" 2>&1 || true
}

echo "1. a wrong identity"
# Refused for the identity, by name; a refusal for anything else (a frame that timed out
# while the host stalled) is tried again on a fresh bus, up to three times.
for try in 1 2 3; do
    up direct
    if ip netns exec $ns "$bin/ecat-drive" --preset ecat-motor \
        --set ethercat.axis.0.product_code=0x1 > "$out/identity.log" 2>&1; then
        echo "ecat-drive started with a wrong product code" >&2
        exit 1
    fi
    grep -q "product 0x1 expected, found" "$out/identity.log" && break
    echo "try $try refused for another reason: $(tail -1 "$out/identity.log")"
    if [ "$try" = 3 ]; then echo "the wrong identity was never refused as such" >&2; exit 1; fi
done
tail -1 "$out/identity.log"

echo "2. a controller whose encoder differs"
drive encoder
control encoder --set drive.axis.0.encoder_lines=2048 \
    --set ethercat.axis.0.increments_per_revolution=8192
grep -h "^error" "$out/encoder.log"

echo "3. TDCGE, 10 s in real time: $runs runs on the emulated drive, $runs over plant-sim"
for i in $(seq "$runs"); do
    up direct
    drive "ecat-$i"
    control "ecat-$i"
    grep -h motor1 "$out/ecat-$i.log" | tail -1
done
down
for i in $(seq "$runs"); do
    "$bin/controller" --preset ecat-motor --spawn-plant --set runtime.service_prefix=$prefix-sim \
        --set runtime.allow_degraded=true --record "$out/sim-$i.csv" \
        --summary-json "$out/sim-$i.json" > "$out/sim-$i.log" 2>&1 || true
    grep -h motor1 "$out/sim-$i.log" | tail -1
done

echo "4. a drive fault and a wire break, 1.5 s into a run"
for drill in fault cut; do
    up wire $drill
    drive "$drill"
    sig=$([ $drill = fault ] && echo USR2 || echo USR1)
    (sleep 1.5 && kill -$sig "$wire") &
    killer=$!
    control "$drill"
    wait $killer
    kill -$sig "$wire"
    sleep 0.3
    grep -h "^error" "$out/$drill.log" || true
    grep -h "reaction" "$out/wire-$drill.log" || true
done
down

echo "5. three sessions 1 s apart with the SM watchdog at 100 ms"
up direct
drive gap
grep -h "SM watchdog" "$out/gap.drive.log"
for g in 1 2 3; do
    sleep 1
    control "gap-$g" --duration-s 4
    grep -h "motor1\|^error" "$out/gap-$g.log"
done
down

# power_cycle: the emulated drive loses power for 0.3 s (its simulator killed, a fresh
# one started: INIT, the motor at 0).
power_cycle() {
    kill -9 "$sim"
    sleep 0.3
    ip netns exec $ns "$KICKCAT_SIM" -i ecs0 -s "$out/motor.json" >> "$out/sim.log" 2>&1 &
    sim=$!
    pids+=($sim)
}

echo "6. a power cycle of the drive between sessions, then 1.5 s into a run"
up direct
drive power
control power-0 --duration-s 2
power_cycle
sleep 3
control power-1 --duration-s 2
# The run in the background and the power cycle here: a power cycle in a subshell
# would start a simulator this shell does not know of.
control power-2 --duration-s 4 &
run=$!
sleep 1.5
power_cycle
wait $run
sleep 3
control power-3 --duration-s 2
for r in power-0 power-1 power-2 power-3; do grep -h "motor1\|^error" "$out/$r.log"; done
grep -h "bus: \|SubDevice found" "$out/power.drive.log"
down

echo "7. three drives on one bus"
# ecat-motor's axis, gains and bus entry three times. The plant section is only there
# to make a valid preset (no 3-axis model of independent motors exists; ecat-drive and
# a controller on the bus do not use it): faraman-at2's arm without its gears.
python3 - > "$out/ecat-3.toml" <<'PRESET'
s = open("config/presets/ecat-motor.toml").read()
arm = open("config/presets/faraman-at2.toml").read()
plant = arm[arm.index("[plant]"):].rstrip() + "\n\n"
plant = plant.replace("gear_ratio = [120.0, 120.0, 120.0]", "gear_ratio = [1.0, 1.0, 1.0]")
s = s[:s.index("[plant]")] + plant + s[s.index("[runtime]"):]
s = s.replace('name = "ecat-motor"', 'name = "ecat-3"')
def triple(head, text):
    i = text.index(head)
    j = text.find("\n\n", i)
    j = len(text.rstrip()) if j < 0 else j
    block = text[i:j]
    copies = [block.replace('name = "motor1"', f'name = "motor{k + 1}"')
                   .replace("bus_position = 0", f"bus_position = {k}") for k in range(3)]
    return text[:i] + "\n\n".join(copies) + text[j:]
for head in ("[[drive.axis]]", "[[controller.joint]]", "[[ethercat.axis]]"):
    s = triple(head, s)
print(s)
PRESET
# three NAME [ARGS]: the three drives on one fresh emulated bus, ecat-drive and a 10 s
# run of the controller on ecat-3.toml, both with ARGS.
three() {
    local name=$1
    shift
    down
    ip netns add $ns
    ip -n $ns link add ecm0 type veth peer name ecs0
    for l in lo ecm0 ecs0; do ip -n $ns link set "$l" up; done
    ip netns exec $ns "$KICKCAT_SIM" -i ecs0 -s "$out/motor.json" "$out/motor.json" \
        "$out/motor.json" > "$out/sim.log" 2>&1 &
    pids+=($!)
    sleep 1
    ip netns exec $ns "$bin/ecat-drive" --config "$out/ecat-3.toml" "$@" \
        --set runtime.service_prefix=$prefix > "$out/$name.drive.log" 2>&1 &
    pids+=($!)
    for _ in $(seq 100); do grep -q "serving" "$out/$name.drive.log" && break; sleep 0.1; done
    "$bin/controller" --config "$out/ecat-3.toml" "$@" --set runtime.service_prefix=$prefix \
        --set runtime.allow_degraded=true --record "$out/$name.csv" \
        --summary-json "$out/$name.json" > "$out/$name.log" 2>&1 || true
    down
}
three three
grep -h "SubDevice found\|expected_wkc" "$out/three.drive.log"
grep -h "^motor\|^error" "$out/three.log"

echo "8. distributed clocks: $runs runs, SYNC0 0.5 ms after each deadline"
# This host's time goes to the reference clock once a second, not every frame (the
# preset's default): the emulated drive steps its motor once per frame it receives,
# so a frame of its own for the time each period would run its motor twice as fast.
dc="--set ethercat.distributed_clocks=true --set ethercat.dc_sync_every=1000"
for i in $(seq "$runs"); do
    up direct
    drive "dc-$i" $dc
    control "dc-$i" $dc
    down
    grep -h "SYNC0 set\|against SYNC0\|host's time" "$out/dc-$i.drive.log"
    grep -h motor1 "$out/dc-$i.log" | tail -1
done
# and the three drives with distributed clocks: one reference, SYNC0 on each.
three dc-three $dc
grep -h "SYNC0 set\|against SYNC0\|host's time" "$out/dc-three.drive.log"
grep -h "^motor\|^error" "$out/dc-three.log"

echo "9. KickCAT's wire break between the first and the second of three drives"
# wait_for FILE PATTERN SECONDS: until FILE holds PATTERN, or the check stops, loudly.
wait_for() {
    for _ in $(seq $(($3 * 10))); do grep -q "$2" "$1" 2>/dev/null && return 0; sleep 0.1; done
    echo "step 9: no \"$2\" in $1 within $3 s:" >&2
    cat "$1" >&2
    exit 1
}
down
ip netns add $ns
ip -n $ns link add ecm0 type veth peer name ecm1
ip -n $ns link add ecs1 type veth peer name ecs0
for l in lo ecm0 ecm1 ecs0 ecs1; do ip -n $ns link set "$l" up; done
# The control channel first: the simulator attaches to it at start.
python3 ecat-drive/live-check/kickcat_link.py ${prefix}_link 0 1 > "$out/link.log" 2>&1 &
link=$!
pids+=($link)
wait_for "$out/link.log" "ready" 5
ip netns exec $ns "$KICKCAT_SIM" -i ecs0 --control ${prefix}_link -s "$out/motor.json" \
    "$out/motor.json" "$out/motor.json" > "$out/sim.log" 2>&1 &
pids+=($!)
# Three axes: inputs 3 x 10 bytes, then outputs 3 x 5 (axis 0's controlword at 30).
ip netns exec $ns python3 ecat-drive/live-check/ecat_wire.py ecm1 ecs1 --pdi-bytes 45 --cw-offset 30 \
    --torque-offset 33 --wkc 9 > "$out/wire-link.log" 2>&1 &
pids+=($!)
sleep 1
ip netns exec $ns "$bin/ecat-drive" --config "$out/ecat-3.toml" \
    --set runtime.service_prefix=$prefix > "$out/link.drive.log" 2>&1 &
pids+=($!)
wait_for "$out/link.drive.log" "serving" 10
preset=(--config "$out/ecat-3.toml")
(sleep 1.5 && kill -USR1 $link) &
killer=$!
control link-1
wait $killer || true
sleep 2.5
control link-2 --duration-s 2
kill -USR2 $link || true
wait_for "$out/link.drive.log" "back in OP" 10
# The motors are where the break left them (the first stopped at its disable; the two
# cut off kept their last torque: docs/ethercat.md), off the trajectory's start: a
# serving controller on the healed bus moves all three home (tdcctl move, from where
# they are).
"$bin/controller" "${preset[@]}" --serve --set runtime.service_prefix=$prefix \
    --set runtime.allow_degraded=true > "$out/link-3.log" 2>&1 &
ctl=$!
pids+=($ctl)
for _ in $(seq 50); do
    "$bin/tdcctl" --service-prefix $prefix status > "$out/link-3.status" 2>/dev/null && break
    sleep 0.2
done
"$bin/tdcctl" --service-prefix $prefix move --to 0,0,0 --duration-s 3 \
    > "$out/link-3.move" 2>&1 || true
kill -INT $ctl 2>/dev/null || true
wait $ctl || true
preset=(--preset ecat-motor)
down
for r in link-1 link-2; do echo "$r: $(grep -h "^motor\|^error" "$out/$r.log" | tr '\n' ' ')"; done
echo "link-3 (on the healed bus): $(cat "$out/link-3.move")"
grep -h "link \|working counter\|reaction" "$out/link.log" "$out/wire-link.log" || true
grep -h "bus: \|SubDevice found\|error" "$out/link.drive.log" || true

python3 - "$out" "$runs" > "$out/report.md" <<'EOF'
import csv, json, math, sys
out, runs = sys.argv[1], int(sys.argv[2])
def load(name):
    rows = [r for r in csv.reader(l for l in open(f"{out}/{name}.csv") if not l.startswith("#"))]
    h, d = rows[0], rows[1:]
    e = [abs(float(r[h.index("motor1_err_rad")])) for r in d]
    u = [float(r[h.index("motor1_cmd_Nm")]) for r in d]
    t = [float(r[h.index("t_s")]) for r in d]
    s = json.load(open(f"{out}/{name}.json"))
    x = s["timing"]["exchange"]
    tv = sum(abs(u[i + 1] - u[i]) for i in range(len(u) - 1)) / max(t[-1] - t[0], 1e-9)
    deg = 180 / math.pi
    return (f"| {name} | {s['ending']} | {len(d)} | {max(e) * deg:.4f} | "
            f"{sum(e) / len(e) * deg:.5f} | {tv:.1f} | {s['timing']['overruns']} | "
            f"{x['p50_us']:.0f} | {x['p99_us']:.0f} | {x['max_us']:.0f} |")
print("| run | ending | cycles | max abs(e), deg | mean abs(e), deg | command TV, N·m/s "
      "| overruns | exchange p50, µs | p99 | max |")
print("|---|---|---|---|---|---|---|---|---|---|")
for kind in ("ecat", "sim", "dc"):
    for i in range(1, runs + 1):
        print(load(f"{kind}-{i}"))
for drill in ("fault", "cut"):
    print(f"\n{drill}: " + "".join(l for l in open(f"{out}/{drill}.log") if l.startswith("error")).strip())
    print("".join(l for l in open(f"{out}/wire-{drill}.log") if "reaction" in l).strip())
print("\nidentity: " + open(f"{out}/identity.log").read().strip().splitlines()[-1])
for g in ("gap-1", "gap-2", "gap-3"):
    text = open(f"{out}/{g}.log").read().splitlines()
    print(f"\n{g}: " + " / ".join(l for l in text if l.startswith(("motor1", "error"))))
print("\nencoder: " + "".join(l for l in open(f"{out}/encoder.log") if l.startswith("error")).strip())
for r in ("power-0", "power-1", "power-2", "power-3"):
    text = open(f"{out}/{r}.log").read().splitlines()
    print(f"\n{r}: " + " / ".join(l for l in text if l.startswith(("motor1", "error"))))
three = json.load(open(f"{out}/three.json"))
x = three["timing"]["exchange"]
print("\nthree drives: " + " / ".join(l.strip() for l in open(f"{out}/three.log")
                                    if l.startswith(("motor", "error"))))
print(f"three drives, exchange: p50 {x['p50_us']:.0f} µs, p99 {x['p99_us']:.0f}, "
      f"max {x['max_us']:.0f}; overruns {three['timing']['overruns']}")
print("\ndistributed clocks, ecat-drive:\n")
for i in range(1, runs + 1):
    for l in open(f"{out}/dc-{i}.drive.log"):
        if "SYNC0 set" in l or "against SYNC0" in l or "host's time" in l:
            print(f"    dc-{i}: " + l.split("Z ", 1)[-1].strip())
for l in open(f"{out}/dc-three.drive.log"):
    if "SYNC0 set" in l or "against SYNC0" in l or "host's time" in l:
        print("    dc-three: " + l.split("Z ", 1)[-1].strip())
print("\ndc-three: " + " / ".join(l.strip() for l in open(f"{out}/dc-three.log")
                                if l.startswith(("motor", "error"))))
print("\nKickCAT's wire break between the first and the second of three drives:\n")
for r in ("link-1", "link-2"):
    text = open(f"{out}/{r}.log").read().splitlines()
    print(f"    {r}: " + " / ".join(l for l in text if l.startswith(("motor", "error"))))
print("    link-3, on the healed bus: tdcctl move --to 0,0,0: "
      + " / ".join(open(f"{out}/link-3.move").read().split("\n")).strip(" /"))
for l in open(f"{out}/link-3.log"):
    if l.startswith(("motor", "error")):
        print("    link-3: " + l.strip())
for f in ("link.log", "wire-link.log"):
    for l in open(f"{out}/{f}"):
        if "link " in l or "working counter" in l or "reaction" in l:
            print("    " + l.strip())
for l in open(f"{out}/link.drive.log"):
    if "bus: " in l or "SubDevice found" in l or "error" in l:
        print("    " + l.split("Z ", 1)[-1].strip())
print("\npower, ecat-drive:\n")
for l in open(f"{out}/power.drive.log"):
    if "bus: " in l or "SubDevice found" in l:
        print("    " + l.split("Z ", 1)[-1].strip())
EOF
echo "report: $out/report.md"
