#!/usr/bin/env python3
"""A wire between a MainDevice's interface and an emulated EtherCAT bus, with faults.

Frames go master -> bus unchanged and bus -> master with the locally administered bit
of the source MAC set, as a real first ESC does (an emulated ESC that leaves it clear
has its replies ignored by ethercrab, which drops frames bearing its own source MAC).
On top of that relay, two faults for the live check of docs/ethercat.md:

- SIGUSR1 toggles a wire break: every frame, both ways, is dropped until the next
  SIGUSR1 (nothing is queued, so nothing arrives late after the heal).
- SIGUSR2 toggles a drive fault: in every reply's LRW datagram of --pdi-bytes bytes,
  the axis' statusword (at --status-offset) reads CiA 402 FAULT and its error code (at
  --error-offset) reads --error-code, as a drive that tripped would report them.

With --wkc N (the working counter of a whole bus's LRW), the wire also watches the
replies: each change between whole and short is printed, with the working counter (a
short one: a SubDevice cut off the bus, for instance by KickCAT's break/heal channel,
see ecat-drive/live-check/kickcat_link.py); a reply that turns short arms the watch for the reaction
below, as a fault does.

Each toggle is printed with the number of frames relayed so far. After a fault is
switched on, the wire watches the MainDevice's frames for the reaction: the first LRW
whose controlword (at --cw-offset) no longer says "enable operation" is printed with the
frames and the milliseconds since the fault began, and the target torque it carries.
SIGTERM/SIGINT exit 0.

Usage: ecat_wire.py MASTER_SIDE_IF BUS_SIDE_IF [--pdi-bytes 15] [--status-offset 0]
       [--error-offset 8] [--error-code 0x2310] [--cw-offset 10] [--torque-offset 13]
       [--wkc N]
"""
import argparse
import select
import signal
import socket
import struct
import sys
import time

ETH_P_ALL = 0x0003
ETHERCAT = b"\x88\xa4"
LRW = 0x0C

state = {"cut": False, "fault": False, "relayed": 0, "dropped": 0, "faulted": 0, "short": False}
# The fault being watched for its reaction: (name, time it began, master frames since).
armed = {"what": None, "t": 0.0, "frames": 0}


def toggle(key):
    def handler(_sig, _frame):
        state[key] = not state[key]
        if state[key]:
            armed.update(what=key, t=time.monotonic(), frames=0)
        print(
            f"{key} {'on' if state[key] else 'off'} after {state['relayed']} frames "
            f"({state['dropped']} dropped, {state['faulted']} faulted)",
            flush=True,
        )

    return handler


def open_raw(ifname):
    s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
    s.bind((ifname, 0))
    return s


def fault_lrw(frame, args):
    """Writes FAULT and the error code into the LRW datagram of the axis' PDI."""
    data = lrw_data(frame, args.pdi_bytes)
    if data is None:
        return frame, False
    f = bytearray(frame)
    (sw,) = struct.unpack_from("<H", f, data + args.status_offset)
    struct.pack_into("<H", f, data + args.status_offset, (sw & ~0x006F) | 0x0008)
    struct.pack_into("<H", f, data + args.error_offset, args.error_code)
    return bytes(f), True


def lrw_data(frame, pdi_bytes):
    """The offset of the data of the frame's LRW datagram of pdi_bytes (its working
    counter follows the data), or None."""
    if len(frame) < 16:
        return None
    (hdr,) = struct.unpack_from("<H", frame, 14)
    end = min(16 + (hdr & 0x07FF), len(frame))
    i = 16
    while i + 10 <= end:
        (lenf,) = struct.unpack_from("<H", frame, i + 6)
        n = lenf & 0x07FF
        if frame[i] == LRW and n == pdi_bytes and i + 12 + n <= len(frame):
            return i + 10
        i += 10 + n + 2
        if not lenf & 0x8000:
            break
    return None


def watch_wkc(frame, args):
    """Reports a reply whose LRW working counter leaves args.wkc, and its return."""
    data = lrw_data(frame, args.pdi_bytes)
    if data is None:
        return
    (wkc,) = struct.unpack_from("<H", frame, data + args.pdi_bytes)
    short = wkc != args.wkc
    if short == state["short"]:
        return
    state["short"] = short
    print(
        f"{'a' if short else 'whole again:'} reply with working counter {wkc} of {args.wkc} "
        f"after {state['relayed']} frames",
        flush=True,
    )
    if short and armed["what"] is None:
        armed.update(what=f"working counter {wkc} of {args.wkc}", t=time.monotonic(), frames=0)


def watch_reaction(frame, args):
    """Reports the first frame of the MainDevice that leaves "operation enabled"."""
    if armed["what"] is None:
        return
    data = lrw_data(frame, args.pdi_bytes)
    if data is None:
        return
    armed["frames"] += 1
    (cw,) = struct.unpack_from("<H", frame, data + args.cw_offset)
    (torque,) = struct.unpack_from("<h", frame, data + args.torque_offset)
    if cw & 0x000F != 0x000F:
        ms = (time.monotonic() - armed["t"]) * 1e3
        print(
            f"reaction to {armed['what']}: controlword {cw:#06x}, target torque {torque}, "
            f"{armed['frames']} frames and {ms:.1f} ms after it began",
            flush=True,
        )
        armed["what"] = None


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("master")
    p.add_argument("bus")
    p.add_argument("--pdi-bytes", type=int, default=15)
    p.add_argument("--status-offset", type=int, default=0)
    p.add_argument("--error-offset", type=int, default=8)
    p.add_argument("--error-code", type=lambda v: int(v, 0), default=0x2310)
    p.add_argument("--cw-offset", type=int, default=10)
    p.add_argument("--torque-offset", type=int, default=13)
    p.add_argument("--wkc", type=int, default=None)
    args = p.parse_args()
    signal.signal(signal.SIGUSR1, toggle("cut"))
    signal.signal(signal.SIGUSR2, toggle("fault"))
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    m, b = open_raw(args.master), open_raw(args.bus)
    print(f"relaying {args.master} <-> {args.bus}", flush=True)
    try:
        while True:
            ready, _, _ = select.select([m, b], [], [])
            for s in ready:
                frame, addr = s.recvfrom(2048)
                if addr[2] == socket.PACKET_OUTGOING:
                    continue
                if len(frame) < 16 or frame[12:14] != ETHERCAT:
                    continue
                if s is m:
                    watch_reaction(frame, args)
                if state["cut"]:
                    state["dropped"] += 1
                    continue
                try:
                    if s is m:
                        b.send(frame)
                    else:
                        f = bytearray(frame)
                        f[6] |= 0x02
                        f = bytes(f)
                        if args.wkc is not None:
                            watch_wkc(f, args)
                        if state["fault"]:
                            f, hit = fault_lrw(f, args)
                            state["faulted"] += hit
                        m.send(f)
                    state["relayed"] += 1
                except OSError as e:
                    # A link that is down: the frame is lost, as on a broken wire.
                    state["dropped"] += 1
                    print(f"send failed: {e}", flush=True)
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
