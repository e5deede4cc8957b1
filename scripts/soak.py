#!/usr/bin/env python3
"""A hardware-free soak of the 3-DOF arm: the controller and plant-sim over iceoryx2 in
lockstep (the same processes and channels as beside a drive, faster than real time),
following a seeded random waypoint trajectory for a given simulated duration, with the
resident memory of both processes sampled through the run. Standard library only.

What it checks at the end, each a failure (exit 1) with its reason:
- the controller exited 0 and its summary says `completed`, the trajectory `succeeded`
  (every cycle within its path tolerance, the goal reached within its tolerance);
- nothing lost on the drive's channels (a gap in their sequence faults the run), no
  failed state-stream send (its samples dropped at the loop's queue are counted and
  reported: the stream is lossy by design);
- the resident memory of each process: its last sample within 1 MiB of its first after
  the start-up (the first sample 3 s in, once both have mapped everything).

Prints a progress line every --every-s seconds of wall time (the controller's own
progress lines are in its log), and writes SOAK_DIR/report.json and report.md.

usage: soak.py [--hours H | --minutes M] [--seed S] [--bin DIR] [--out DIR] [--every-s S]
"""
import argparse
import json
import os
import random
import subprocess
import sys
import time

HOME = (0.0, 0.7853981633974483, 3.141592653589793)
# Waypoints within ±0.05 rad of home, one every 2 s: at most 0.05 rad/s on average,
# far inside the arm's envelope (0.44 rad/s, ±2 × the paper's amplitude).
SPREAD, SPACING_S = 0.05, 2.0


def rss_kib(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return -1


def children(pid: int) -> list:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(p) for p in f.read().split()]
    except OSError:
        return []


def trajectory(path: str, duration_s: float, seed: int) -> int:
    rng = random.Random(seed)
    n = max(1, int(duration_s / SPACING_S))
    with open(path, "w") as f:
        f.write("t_s,waist,shoulder,elbow\n")
        for k in range(1, n + 1):
            q = [h + rng.uniform(-SPREAD, SPREAD) for h in HOME] if k < n else HOME
            f.write(f"{k * SPACING_S:.3f}," + ",".join(f"{x:.6f}" for x in q) + "\n")
    return n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--hours", type=float)
    g.add_argument("--minutes", type=float)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--bin", default="target/release")
    ap.add_argument("--out", default="out/soak")
    ap.add_argument("--every-s", type=float, default=10.0)
    a = ap.parse_args()
    duration_s = 3600.0 * a.hours if a.hours else 60.0 * (a.minutes or 10.0)
    if not (0 < duration_s <= 86400.0):
        print(f"error: duration {duration_s} s: must be in (0, 86400] (a trajectory lasts at most a day)", file=sys.stderr)
        return 2
    os.makedirs(a.out, exist_ok=True)
    traj = os.path.join(a.out, "trajectory.csv")
    waypoints = trajectory(traj, duration_s, a.seed)
    summary = os.path.join(a.out, "summary.json")
    log_path = os.path.join(a.out, "controller.log")
    prefix = f"soak-{os.getpid()}"
    cmd = [
        os.path.join(a.bin, "controller"), "--preset", "faraman-at2", "--backend", "iceoryx2",
        "--spawn-plant", "--mode", "lockstep", "--service-prefix", prefix,
        "--trajectory", traj, "--summary-json", summary, "--progress-s", "30",
    ]
    began = time.monotonic()
    with open(log_path, "w") as log:
        ctl = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=log, env={**os.environ, "NO_COLOR": "1"})
        samples = []  # (wall s, controller KiB, plant-sim KiB)
        last_print = began
        try:
            while ctl.poll() is None:
                time.sleep(1.0)
                kids = children(ctl.pid)
                now = time.monotonic() - began
                samples.append((now, rss_kib(ctl.pid), rss_kib(kids[0]) if kids else -1))
                if time.monotonic() - last_print >= a.every_s:
                    last_print = time.monotonic()
                    print(f"soak: {now:.0f} s of wall time, controller {samples[-1][1]} KiB, "
                          f"plant-sim {samples[-1][2]} KiB resident", flush=True)
        except KeyboardInterrupt:
            ctl.send_signal(2)
            ctl.wait()
            print("soak: interrupted", file=sys.stderr)
            return 1
    wall = time.monotonic() - began
    failures = []
    if ctl.returncode != 0:
        failures.append(f"controller exited {ctl.returncode} (see {log_path})")
    try:
        with open(summary) as f:
            s = json.load(f)
    except (OSError, ValueError) as e:
        s = {}
        failures.append(f"{summary}: {e}")
    if s.get("ending") != "completed":
        failures.append(f"ending {s.get('ending')!r}: {s.get('reason')}")
    if (s.get("trajectory") or {}).get("result") != "succeeded":
        failures.append(f"trajectory: {s.get('trajectory')}")
    # The state stream is lossy by design (the loop never waits for its publisher
    # thread): at 150× real time its queue overflows now and then. Its drops are counted
    # and reported, not failed; the drive's channels lose nothing or the run faults.
    stream = (s.get("service") or {}).get("state_stream") or {}
    if stream.get("send_failed", 0):
        failures.append(f"state stream sends failed: {stream}")
    # Memory: from the first sample at least 3 s in (both processes mapped) to the last.
    steady = [x for x in samples if x[0] >= 3.0 and x[1] > 0 and x[2] > 0] or samples
    drift = {}
    if len(steady) >= 2:
        for i, name in ((1, "controller"), (2, "plant_sim")):
            drift[name] = {"first_kib": steady[0][i], "last_kib": steady[-1][i],
                           "max_kib": max(x[i] for x in steady)}
            if abs(steady[-1][i] - steady[0][i]) > 1024:
                failures.append(f"{name} resident memory went from {steady[0][i]} to {steady[-1][i]} KiB")
    else:
        failures.append("too short to sample memory twice after the start-up (3 s)")
    cycles = s.get("cycles", 0)
    report = {
        "simulated_s": duration_s, "wall_s": wall, "speed": duration_s / wall if wall else 0,
        "seed": a.seed, "waypoints": waypoints, "cycles": cycles,
        "cycles_per_s": cycles / wall if wall else 0, "memory": drift,
        "joints": s.get("joints"), "trajectory": s.get("trajectory"),
        "state_stream": stream, "failures": failures,
    }
    with open(os.path.join(a.out, "report.json"), "w") as f:
        json.dump(report, f, indent=2)
    with open(os.path.join(a.out, "report.md"), "w") as f:
        f.write(f"# Soak: {duration_s / 3600:.2f} simulated hours of the 3-DOF arm over iceoryx2\n\n")
        f.write(f"- wall time {wall:.0f} s ({duration_s / wall:.0f}× real time), {cycles} cycles, seed {a.seed}, {waypoints} waypoints\n")
        for name, d in drift.items():
            f.write(f"- {name}: resident {d['first_kib']} → {d['last_kib']} KiB (max {d['max_kib']})\n")
        for j in s.get("joints") or []:
            f.write(f"- {j.get('name')}: max |e| {j.get('max_abs_error')}, mean |e| {j.get('mean_abs_error')}\n")
        f.write(f"- state stream: {stream.get('samples')} samples, {stream.get('dropped')} dropped at the loop's queue (lossy by design)\n")
        f.write(f"- result: {'PASS' if not failures else 'FAIL: ' + '; '.join(failures)}\n")
    print(f"soak: {duration_s:.0f} simulated s in {wall:.0f} s of wall time ({cycles} cycles), memory {drift}")
    if failures:
        for x in failures:
            print(f"FAIL: {x}", file=sys.stderr)
        return 1
    print("OK: every check held")
    return 0


if __name__ == "__main__":
    sys.exit(main())
