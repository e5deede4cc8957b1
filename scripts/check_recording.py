#!/usr/bin/env python3
"""Reads a controller CSV recording back and proves it lossless: every command
sequence number 1..N exactly once, in order, and N equal to the cycles the summary says
ran. Exit status 0 only if so.

usage: check_recording.py RECORDING.csv [SUMMARY.json]
"""
import csv
import json
import sys


def main() -> int:
    if len(sys.argv) not in (2, 3):
        print(__doc__, file=sys.stderr)
        return 2
    path = sys.argv[1]
    rows = 0
    expected = 1
    missing = 0
    duplicated = 0
    out_of_order = 0
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        if header[:3] != ["seq", "cycle", "t_s"]:
            print(f"{path}: unexpected header {header[:3]}", file=sys.stderr)
            return 1
        for row in reader:
            rows += 1
            seq = int(row[0])
            if seq == expected:
                expected += 1
            elif seq > expected:
                missing += seq - expected
                expected = seq + 1
            elif seq == expected - 1:
                duplicated += 1
            else:
                out_of_order += 1
    print(f"{path}: {rows} rows, seq 1..{expected - 1}, missing {missing}, duplicated {duplicated}, out of order {out_of_order}")
    ok = missing == 0 and duplicated == 0 and out_of_order == 0
    if len(sys.argv) == 3:
        summary = json.load(open(sys.argv[2]))
        cycles = summary["cycles"]
        lost = summary.get("recording", {}).get("lost", 0)
        print(f"{sys.argv[2]}: {cycles} cycles ran, recorder reports {lost} lost")
        ok = ok and cycles == rows and lost == 0
    print("LOSSLESS" if ok else "NOT LOSSLESS")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
