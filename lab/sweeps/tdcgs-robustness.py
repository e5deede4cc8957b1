#!/usr/bin/env python3
"""TDCGS against TDCGE over Coulomb friction 0.5-2x and payload inertia +-30 %, on the
three presets, with `tdcctl sweep` (docs/reproduce.md#tdcgs-tdcge-with-a-stick-gain-this-projects-law).

    lab/sweeps/tdcgs-robustness.py [TDCCTL] > tables.md

The gains are the presets' own, fixed for every plant; TDCGS takes `mbar_stick` = 2*M-bar
(1-DOF arm: 1.3, which keeps within the stability bound at the lightest mass). Coulomb
friction and stiction are scaled together (stiction must stay at or above Coulomb). The
payload: the 1-DOF arm's mass, the JTM10's moving mass, the 3-DOF arm's link 3 (forearm
with the wrist lumped in) mass and inertia tensor. Prints one Markdown table per preset:
max |error| and chattering (command total variation per second) under each law, and
TDCGS's error as a fraction of TDCGE's.
"""
import csv
import itertools
import json
import os
import subprocess
import sys
import tempfile

TDCCTL = sys.argv[1] if len(sys.argv) > 1 else "target/release/tdcctl"
FRICTION = [0.5, 1.0, 2.0]
PAYLOAD = [0.7, 1.0, 1.3]
DEG = 180 / 3.141592653589793


def sweep(preset, sets):
    with tempfile.TemporaryDirectory() as d:
        out = os.path.join(d, "sweep.csv")
        args = [TDCCTL, "sweep", "--preset", preset, "--grid", "controller.law=tdcge,tdcgs",
                "--out", out]
        for s in sets:
            args += ["--set", s]
        r = subprocess.run(args, capture_output=True, text=True)
        if r.returncode != 0:
            sys.exit(f"{preset} {' '.join(sets)}: {r.stderr.strip()}")
        return list(csv.DictReader(l for l in open(out) if not l.startswith("#")))


def scaled_friction(coulomb, stiction, f):
    sets = []
    for j, (c, s) in enumerate(zip(coulomb, stiction)):
        sets += [f"plant.friction.{j}.coulomb={c * f:.6g}",
                 f"plant.friction.{j}.stiction={s * f:.6g}"]
    return sets


PRESETS = {
    "pendulum": dict(
        unit=("°", DEG), stick=[1.3],
        sets=lambda f, m: scaled_friction([5.0], [5.0], f)
        + [f"plant.pendulum.mass_kg={1.0 * m:.6g}"]),
    "jtm10": dict(
        unit=("mm", 1e3), stick=[0.6],
        sets=lambda f, m: scaled_friction([2.5], [3.5], f)
        + [f"plant.jtm10.mass_kg={3.0 * m:.6g}"]),
    "faraman-at2": dict(
        unit=("°", DEG), stick=[0.062, 0.048, 0.0384],
        sets=lambda f, m: scaled_friction([19.1, 19.1, 9.57], [22.9, 22.9, 11.5], f)
        + [f"plant.rrr_arm.link.2.mass_kg={6.05 * m:.6g}",
           "plant.rrr_arm.link.2.inertia_kg_m2=" + json.dumps(
               [[round(v * m, 7) for v in row] for row in
                [[0.196015, -0.000284, -0.007284], [-0.000284, 0.196226, -0.005059],
                 [-0.007284, -0.005059, 0.013106]]])]),
}

for preset, p in PRESETS.items():
    name, k = p["unit"]
    print(f"\n**{preset}** (max |error| in {name}, chattering per s)\n")
    print("| Coulomb | payload | joint | TDCGE error | TDCGE chattering | TDCGS error "
          "| TDCGS chattering | error ratio | chattering ratio |")
    print("|---|---|---|---|---|---|---|---|---|")
    worst = 0.0
    chatter = []
    for f, m in itertools.product(FRICTION, PAYLOAD):
        sets = [f"controller.joint.{j}.mbar_stick={s}" for j, s in enumerate(p["stick"])]
        rows = sweep(preset, sets + p["sets"](f, m))
        by = {(r["controller.law"], r["joint"]): r for r in rows}
        for joint in dict.fromkeys(r["joint"] for r in rows):
            ge, gs = by[("tdcge", joint)], by[("tdcgs", joint)]
            for r in (ge, gs):
                if r["ending"] != "completed":
                    sys.exit(f"{preset} ×{f} ×{m} {joint}: {r['ending']}")
            e0, e1 = float(ge["max_abs_error"]), float(gs["max_abs_error"])
            c0, c1 = float(ge["chattering_per_s"]), float(gs["chattering_per_s"])
            worst = max(worst, e1 / e0)
            chatter.append(c1 / c0)
            print(f"| ×{f:g} | ×{m:g} | {joint} | {e0 * k:.5f} | {c0:.1f} | {e1 * k:.5f} | "
                  f"{c1:.1f} | {e1 / e0:.2f} | {c1 / c0:.3f} |")
    print(f"\nTDCGS's error is at most {worst:.2f} of TDCGE's on every plant and joint; "
          f"its chattering {min(chatter):.3f} to {max(chatter):.3f} of TDCGE's.")
