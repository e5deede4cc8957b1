#!/usr/bin/env python3
"""Kills a real-time recording run with SIGKILL and reads what it left, with a reader
other than the controller's own: the `mcap` Python package for the MCAP file, plain
text for the CSV.

For each of X.mcap and X.csv: starts `controller --mode realtime --duration-s 30
--record X` (in-process backend), waits for its "session agreed" line, lets it run
--run-s seconds (3), kills it (SIGKILL) and checks that

- the file holds at least one cycle, and (MCAP) has no footer: the kill cut it short;
- every cycle read is whole (MCAP: a JSON message in a chunk whose CRC matches; CSV: a
  row ending in a newline with the header's number of fields) and they are numbered
  `seq` 1, 2, 3... with no gap, in increasing time;
- (MCAP) nothing but the torn open chunk follows the last whole chunk;
- the last cycle kept is recent: its `t_s` (the period index on the wall clock, so it
  jumps over skipped periods) is at least the time from the handshake to the kill less
  0.35 s. That is the bound of tests/recording.rs: the writer hands its records to the
  kernel at least every 100 ms (for MCAP by closing the open chunk), so a kill loses at
  most the last 100 ms; and the loop's t = 0 comes after the handshake line, once the
  real-time set-up (mlockall, SCHED_FIFO, stack prefault) is done, which with a loaded
  2-core machine's scheduling is allowed 250 ms.

Prints what was kept and lost; exits 1 with the reason on any failure, 2 on bad usage.

usage: check_mcap_crash.py [CONTROLLER] [WORK_DIR] [--run-s S]
  CONTROLLER  default target/release/controller
  WORK_DIR    default a fresh temporary directory
"""
import argparse
import json
import os
import signal
import struct
import subprocess
import sys
import tempfile
import time

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Chunk, Footer, Message, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk

TOPIC = "/tdc/cycle"
# The supervisor's transitions, on their own channel (checked as JSON, not counted).
EVENTS = "/tdc/supervisor"
STATES = {"disabled", "enabling", "enabled", "stopping", "faulted"}
FLUSH_S = 0.100  # controller/src/recorder.rs FLUSH_EVERY
STARTUP_SLACK_S = 0.250  # as tests/recording.rs
HANDSHAKE_TIMEOUT_S = 30.0


class Failure(Exception):
    pass


def record_and_kill(controller: str, path: str, run_s: float) -> float:
    """Runs a real-time recording to `path`, kills it `run_s` after its handshake and
    returns how long after the handshake the kill came, seconds."""
    for stale in (path, path + ".log"):
        if os.path.exists(stale):
            os.remove(stale)
    log = open(path + ".log", "wb")
    cmd = [
        controller,
        "--mode", "realtime",
        "--duration-s", "30",
        # As tests/recording.rs: run where the real-time set-up is refused (no
        # CAP_SYS_NICE) and through a VM's pauses, which a 50 ms watchdog would stop.
        "--set", "runtime.allow_degraded=true",
        "--set", "runtime.watchdog_ms=0",
        "--record", path,
    ]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=log)
    try:
        deadline = time.monotonic() + HANDSHAKE_TIMEOUT_S
        while True:
            with open(path + ".log", "rb") as f:
                if b"session agreed" in f.read():
                    break
            if proc.poll() is not None:
                raise Failure(f"controller exited ({proc.returncode}) before its handshake; log in {path}.log")
            if time.monotonic() > deadline:
                raise Failure(f"no 'session agreed' line within {HANDSHAKE_TIMEOUT_S:.0f} s; log in {path}.log")
            time.sleep(0.005)
        agreed = time.monotonic()
        time.sleep(run_s)
        if proc.poll() is not None:
            raise Failure(f"controller exited ({proc.returncode}) before it was killed; log in {path}.log")
        proc.send_signal(signal.SIGKILL)
        killed_after = time.monotonic() - agreed
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()
    if proc.returncode != -signal.SIGKILL:
        raise Failure(f"controller ended with {proc.returncode}, not by SIGKILL")
    return killed_after


def runs_past_end(f, offset: int, size: int) -> bool:
    """Whether the record at `offset` is cut off by the end of the file."""
    if offset + 9 > size:
        return True
    f.seek(offset)
    length = struct.unpack("<Q", f.read(9)[1:])[0]
    return offset + 9 + length > size


def read_mcap(path: str):
    """Streams a killed MCAP file with `mcap.stream_reader.StreamReader`, which reads
    records in file order and needs no summary section or footer; returns (messages as
    (log_time, JSON), whole chunks, longest chunk's time span s, bytes of torn tail).
    The reader stops with an error at the torn open chunk, which must be the last
    record in the file."""
    size = os.path.getsize(path)
    messages, chunks, channels, span_ns = [], 0, {}, 0
    metadata, attachments = {}, {}
    end_of_whole = 0  # file offset after the last whole record
    with open(path, "rb") as f:
        records = StreamReader(f, emit_chunks=True, validate_crcs=True).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except (McapError, ValueError) as e:
                # (struct.error and a CRC mismatch are ValueErrors.) Only the file's last
                # record may be unreadable: the open chunk, whose declared length runs past
                # the end (the mcap crate writes 2^64 - 1 until it closes the chunk).
                if not runs_past_end(f, end_of_whole, size):
                    raise Failure(f"{path}: unreadable record at byte {end_of_whole} of {size}, not the last: {e!r}")
                break
            if isinstance(record, Footer):
                raise Failure(f"{path}: has a footer: the run ended before the kill")
            if isinstance(record, Metadata):
                metadata[record.name] = dict(record.metadata)
            if isinstance(record, Attachment):
                attachments[record.name] = record
            inner = [record]
            if isinstance(record, Chunk):
                chunks += 1
                span_ns = max(span_ns, record.message_end_time - record.message_start_time)
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except (McapError, ValueError, EOFError) as e:
                    raise Failure(f"{path}: chunk {chunks} fails its CRC or does not parse: {e!r}")
            for r in inner:
                if isinstance(r, Channel):
                    channels[r.id] = r
                elif isinstance(r, Message):
                    channel = channels.get(r.channel_id)
                    if channel is not None and channel.topic == EVENTS and channel.message_encoding == "json":
                        try:
                            event = json.loads(r.data)
                        except ValueError as e:
                            raise Failure(f"{path}: a supervisor transition is not JSON: {e}")
                        if event.get("to") not in STATES:
                            raise Failure(f"{path}: a transition to an unknown state: {event}")
                        continue
                    if channel is not None and channel.topic == "/tdc/parameters":
                        continue
                    if channel is None or channel.topic != TOPIC or channel.message_encoding != "json":
                        raise Failure(f"{path}: message on channel {r.channel_id}, not a JSON {TOPIC}")
                    try:
                        messages.append((r.log_time, json.loads(r.data)))
                    except ValueError as e:
                        raise Failure(f"{path}: message {len(messages) + 1} is not JSON: {e}")
            end_of_whole = f.tell()
    return messages, chunks, span_ns / 1e9, size - end_of_whole, metadata, attachments


def read_csv(path: str):
    """The rows of a killed CSV recording as (seq, t_s), each checked whole."""
    with open(path, "rb") as f:
        text = f.read().decode()
    if not text.endswith("\n"):
        raise Failure(f"{path}: ends in a partial row: {text[text.rfind(chr(10)) + 1:]!r}")
    lines = text.splitlines()
    header = lines[0].split(",")
    if header[:3] != ["seq", "cycle", "t_s"]:
        raise Failure(f"{path}: unexpected header {header[:3]}")
    if header[-1] != "state":
        raise Failure(f"{path}: the last column is {header[-1]!r}, not state")
    rows = []
    for n, line in enumerate(lines[1:], start=2):
        # The supervisor's transitions are comment lines where they happened.
        if line.startswith("# transition "):
            continue
        fields = line.split(",")
        try:
            if len(fields) != len(header):
                raise ValueError(f"{len(fields)} fields, header has {len(header)}")
            [float(x) for x in fields[:-1]]
            if fields[-1] not in STATES:
                raise ValueError(f"state {fields[-1]!r}")
            rows.append((int(fields[0]), float(fields[2])))
        except ValueError as e:
            raise Failure(f"{path}: line {n} is not a whole row ({e}): {line!r}")
    return rows


def check_order(path: str, cycles):
    """`cycles` as (seq, time): seq 1..N with no gap, time increasing."""
    if not cycles:
        raise Failure(f"{path}: no cycle was recorded")
    for i, (seq, t) in enumerate(cycles):
        if seq != i + 1:
            raise Failure(f"{path}: cycle {i + 1} has seq {seq}: a gap or disorder")
        if i and t <= cycles[i - 1][1]:
            raise Failure(f"{path}: seq {seq}: time {t} not after {cycles[i - 1][1]}")


def check_recent(path: str, last_t_s: float, killed_after: float) -> float:
    lost = killed_after - last_t_s
    if lost > FLUSH_S + STARTUP_SLACK_S:
        raise Failure(
            f"{path}: last kept cycle at t = {last_t_s:.3f} s, killed {killed_after:.3f} s after the handshake: "
            f"{lost:.3f} s lost, more than {FLUSH_S:.3f} s flush + {STARTUP_SLACK_S:.3f} s start-up"
        )
    return lost


def check_mcap(controller: str, work: str, run_s: float):
    path = os.path.join(work, "killed.mcap")
    killed_after = record_and_kill(controller, path, run_s)
    messages, chunks, span, tail, metadata, attachments = read_mcap(path)
    check_order(path, [(m.get("seq"), t) for t, m in messages])
    # Log times on the epoch: the wall clock at t = 0 plus t_s, one offset for all.
    epoch = messages[0][0] - round(messages[0][1]["t_s"] * 1e9)
    if epoch < 1_577_836_800 * 10**9:  # 2020-01-01
        raise Failure(f"{path}: log times start at {epoch} ns: not on the epoch")
    for t, m in messages:
        if epoch + round(m["t_s"] * 1e9) != t:
            raise Failure(f"{path}: seq {m['seq']}: log_time {t} ns is not the epoch {epoch} + t_s {m['t_s']} s")
    tdc = metadata.get("tdc")
    if not tdc or not tdc.get("commit") or tdc.get("preset") != "pendulum" or len(tdc.get("digest", "")) != 16:
        raise Failure(f"{path}: no tdc metadata record with commit, preset and digest: {metadata}")
    preset = attachments.get("preset.toml")
    if preset is None or b"[controller]" not in preset.data:
        raise Failure(f"{path}: no preset.toml attachment holding the preset: {list(attachments)}")
    last = messages[-1][1]["t_s"]
    lost = check_recent(path, last, killed_after)
    print(
        f"{path}: killed {killed_after:.3f} s after the handshake; kept {len(messages)} messages "
        f"(seq 1..{len(messages)}) in {chunks} whole chunks of at most {span:.3f} s, last t_s {last:.3f} s; "
        f"{lost:.3f} s lost (bound {FLUSH_S + STARTUP_SLACK_S:.3f}); torn tail {tail} bytes; no footer"
    )


def check_csv(controller: str, work: str, run_s: float):
    path = os.path.join(work, "killed.csv")
    killed_after = record_and_kill(controller, path, run_s)
    rows = read_csv(path)
    check_order(path, rows)
    last = rows[-1][1]
    lost = check_recent(path, last, killed_after)
    print(
        f"{path}: killed {killed_after:.3f} s after the handshake; kept {len(rows)} whole rows "
        f"(seq 1..{len(rows)}), last t_s {last:.3f} s; {lost:.3f} s lost (bound {FLUSH_S + STARTUP_SLACK_S:.3f})"
    )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("controller", nargs="?", default="target/release/controller")
    p.add_argument("work_dir", nargs="?")
    p.add_argument("--run-s", type=float, default=3.0, help="seconds from handshake to kill")
    args = p.parse_args()
    if not os.access(args.controller, os.X_OK):
        print(f"error: {args.controller}: not an executable (build it: cargo build --release --workspace --bins)", file=sys.stderr)
        return 2
    work = args.work_dir or tempfile.mkdtemp(prefix="tdc-mcap-crash-")
    os.makedirs(work, exist_ok=True)
    try:
        check_mcap(args.controller, work, args.run_s)
        check_csv(args.controller, work, args.run_s)
    except Failure as e:
        print(f"FAIL: {e}", file=sys.stderr)
        return 1
    print("OK: a killed run keeps all but its last flush period, every cycle whole and in order")
    return 0


if __name__ == "__main__":
    sys.exit(main())
