#!/usr/bin/env python3
"""Breaks and heals the wire between two SubDevices of KickCAT's network_simulator.

network_simulator takes a control channel (`--control NAME`): a shared-memory segment
that the host creates and the simulator attaches to at start, holding two rings of
commands and events, each behind a process-shared mutex (KickCAT's
lib/include/kickcat/SimulatorControl.h, LockedRing.h and Ring.h, at f10386d). This is a
client of that channel for the live check of docs/ethercat.md, so that a wire break
between two emulated drives is KickCAT's own, not a relay's.

    kickcat_link.py NAME A B

creates the channel NAME (start the simulator with `--control NAME` after it prints
"ready"), then on SIGUSR1 breaks the link between SubDevices A and B (simulator
indices, 0 the nearest the MainDevice) and on SIGUSR2 heals it. Each command is printed
when sent and when the simulator acknowledges it, with CLOCK_MONOTONIC seconds. The
simulator's frame statistics (an event every 1000 frames) are drained and counted, so
that its event ring never fills: a full ring would stop it applying commands. SIGTERM or
SIGINT removes the segment and exits 0.

The layout is x86-64 Linux's (glibc's pthread types), 4296 bytes, as sizeof() gives it
compiled against KickCAT's headers. The simulator checks only the magic and that size
when it attaches: on a mismatch it prints "Failed to attach control channel" and exits.
The simulator applies commands after serving a frame, so a command is acknowledged only
while a MainDevice sends frames.

The rings' mutexes are taken with trylock, never waited on: a simulator killed while it
held one cannot hang this client, and SIGTERM still removes the segment.
"""
import ctypes
import mmap
import os
import signal
import sys
import time

RING = 64  # ControlChannel::RING_SIZE
MAGIC = 0x53494D43  # 'SIMC'
EBUSY = 16
PTHREAD_PRIO_INHERIT = 1
PTHREAD_PROCESS_SHARED = 1
CLOCK_MONOTONIC = 1


class Mutex(ctypes.Union):  # pthread_mutex_t: 40 bytes, 8-aligned
    _fields_ = [("bytes", ctypes.c_char * 40), ("align", ctypes.c_long)]


class Cond(ctypes.Union):  # pthread_cond_t: 48 bytes, 8-aligned
    _fields_ = [("bytes", ctypes.c_char * 48), ("align", ctypes.c_longlong)]


class Attr(ctypes.Union):  # pthread_mutexattr_t, pthread_condattr_t: 4 bytes
    _fields_ = [("bytes", ctypes.c_char * 4), ("align", ctypes.c_int)]


class SetLink(ctypes.Structure):
    _fields_ = [("node_a", ctypes.c_uint16), ("node_b", ctypes.c_uint16), ("up", ctypes.c_uint8)]


class SetClockJitter(ctypes.Structure):
    _fields_ = [("node", ctypes.c_uint16), ("amplitude_ns", ctypes.c_int64)]


class ControlPayload(ctypes.Union):
    _fields_ = [("set_link", SetLink), ("set_clock_jitter", SetClockJitter)]


class ControlCommand(ctypes.Structure):
    _fields_ = [("type", ctypes.c_uint16), ("payload", ControlPayload)]


class SetLinkAck(ctypes.Structure):
    _fields_ = [("link", SetLink), ("ok", ctypes.c_uint8)]


class SetClockJitterAck(ctypes.Structure):
    _fields_ = [("cmd", SetClockJitter), ("ok", ctypes.c_uint8)]


class SimStats(ctypes.Structure):
    _fields_ = [(k, ctypes.c_uint64) for k in ("window", "min_ns", "max_ns", "avg_ns")]


class EventPayload(ctypes.Union):
    _fields_ = [
        ("set_link_ack", SetLinkAck),
        ("set_clock_jitter_ack", SetClockJitterAck),
        ("stats", SimStats),
    ]


class ControlEvent(ctypes.Structure):
    _fields_ = [("type", ctypes.c_uint16), ("payload", EventPayload)]


def locked_ring(item):
    class Ring(ctypes.Structure):
        _fields_ = [("head", ctypes.c_uint32), ("tail", ctypes.c_uint32), ("data", item * RING)]

    class Context(ctypes.Structure):
        _fields_ = [("lock", Mutex), ("cond", Cond), ("ring", Ring)]

    return Context


class Storage(ctypes.Structure):
    _fields_ = [
        ("magic", ctypes.c_uint32),
        ("layout_size", ctypes.c_uint32),
        ("commands", locked_ring(ControlCommand)),
        ("events", locked_ring(ControlEvent)),
    ]


SET_LINK, SET_LINK_ACK, FRAME_STATS = 0, 0, 2  # the Type enums' values

libc = ctypes.CDLL(None, use_errno=True)


def check(rc, what):
    if rc != 0:
        raise OSError(rc, f"{what}: {os.strerror(rc)}")


def init_shared(kind, obj, settings):
    """pthread_{kind}_init of obj with an attribute object given each (setter, value)."""
    attr = Attr()

    def call(name, *args):
        function = f"pthread_{kind}{name}"
        check(getattr(libc, function)(*args), function)

    call("attr_init", ctypes.byref(attr))
    try:
        for setter, value in settings:
            call(f"attr_{setter}", ctypes.byref(attr), value)
        call("_init", ctypes.byref(obj), ctypes.byref(attr))
    finally:
        getattr(libc, f"pthread_{kind}attr_destroy")(ctypes.byref(attr))


class Channel:
    """The host's side: creates the segment and initialises it as ControlChannel does."""

    def __init__(self, name):
        self.path = "/dev/shm/" + name.lstrip("/")
        self.map = None
        try:
            os.unlink(self.path)  # a stale segment from a crashed run
        except FileNotFoundError:
            pass
        try:
            self._create()
        except BaseException:
            self.close()
            raise

    def _create(self):
        fd = os.open(self.path, os.O_CREAT | os.O_RDWR, 0o777)
        try:
            os.ftruncate(fd, ctypes.sizeof(Storage))
            self.map = mmap.mmap(fd, ctypes.sizeof(Storage))
        finally:
            os.close(fd)
        self.s = Storage.from_buffer(self.map)
        for ctx in (self.s.commands, self.s.events):
            # As KickCAT's Mutex::init and ConditionVariable::init do for shared storage.
            init_shared("mutex", ctx.lock, [("setprotocol", PTHREAD_PRIO_INHERIT),
                                            ("setpshared", PTHREAD_PROCESS_SHARED)])
            init_shared("cond", ctx.cond, [("setclock", CLOCK_MONOTONIC),
                                           ("setpshared", PTHREAD_PROCESS_SHARED)])
            ctx.ring.head = ctx.ring.tail = 0
        self.s.layout_size = ctypes.sizeof(Storage)
        self.s.magic = MAGIC  # stamped last: the simulator attaches only to a ready one

    def _locked(self, ctx, body, busy):
        """body(ring) under the ring's mutex, or `busy` if the simulator holds it now."""
        rc = libc.pthread_mutex_trylock(ctypes.byref(ctx.lock))
        if rc == EBUSY:
            return busy
        check(rc, "pthread_mutex_trylock")
        try:
            return body(ctx.ring)
        finally:
            libc.pthread_mutex_unlock(ctypes.byref(ctx.lock))

    def send(self, cmd):
        """True: queued; False: the ring is full; None: busy, try again."""

        def push(ring):
            if (ring.head - ring.tail) & 0xFFFFFFFF >= RING:
                return False
            ring.data[ring.head % RING] = cmd
            ring.head = (ring.head + 1) & 0xFFFFFFFF
            libc.pthread_cond_signal(ctypes.byref(self.s.commands.cond))
            return True

        return self._locked(self.s.commands, push, None)

    def next_event(self):
        def pop(ring):
            if ring.head == ring.tail:
                return None
            event = ControlEvent.from_buffer_copy(ring.data[ring.tail % RING])
            ring.tail = (ring.tail + 1) & 0xFFFFFFFF
            return event

        return self._locked(self.s.events, pop, None)

    def close(self):
        """Removes the segment first, whatever else fails."""
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            pass
        self.s = None
        if self.map is not None:
            try:
                self.map.close()
            except BufferError:
                pass  # a traceback still holds a view of it; the process is ending


def main():
    if len(sys.argv) != 4:
        sys.exit("usage: kickcat_link.py NAME A B")
    name = sys.argv[1]
    try:
        a, b = int(sys.argv[2]), int(sys.argv[3])
    except ValueError:
        sys.exit(f"kickcat_link.py: A and B must be SubDevice indices, got {sys.argv[2:]}")
    if not (0 <= a < 65536 and 0 <= b < 65536) or a == b:
        sys.exit(f"kickcat_link.py: A and B must be two different indices 0..65535, got {a} {b}")
    wanted = []  # set by the signal handlers, carried out by the loop (never under the lock)
    signal.signal(signal.SIGUSR1, lambda *_: wanted.append(0))
    signal.signal(signal.SIGUSR2, lambda *_: wanted.append(1))
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    channel = None
    stats = 0
    unanswered = None  # when the last command was sent, until its ack
    try:
        channel = Channel(name)
        print(f"control channel {name} ready ({ctypes.sizeof(Storage)} bytes); "
              f"SIGUSR1 breaks {a}-{b}, SIGUSR2 heals it", flush=True)
        while not stop:
            while wanted:
                up = wanted[0]
                cmd = ControlCommand(type=SET_LINK)
                cmd.payload.set_link = SetLink(a, b, up)
                sent = channel.send(cmd)
                if sent is None:
                    break  # the simulator holds the lock: the next round
                wanted.pop(0)
                what = "heal" if up else "break"
                print(f"{time.monotonic():.6f} {what} {a}-{b} "
                      f"{'sent' if sent else 'NOT sent: the command ring is full'}", flush=True)
                if sent:
                    unanswered = time.monotonic()
            while (event := channel.next_event()) is not None:
                if event.type == FRAME_STATS:
                    stats += 1
                elif event.type == SET_LINK_ACK:
                    ack = event.payload.set_link_ack
                    what = ("healed" if ack.link.up else "broken") if ack.ok else "REFUSED"
                    print(f"{time.monotonic():.6f} link {a}-{b} {what} "
                          f"(acknowledged; {stats} statistics events so far)", flush=True)
                    unanswered = None
            if unanswered is not None and time.monotonic() - unanswered > 1.0:
                print("no acknowledgement within 1 s: is the simulator running with "
                      f"--control {name}, did it attach (its log), and is a MainDevice "
                      "sending it frames (it applies commands only after a frame)?",
                      flush=True)
                unanswered = None
            time.sleep(0.002)
    finally:
        if channel is not None:
            channel.close()


if __name__ == "__main__":
    main()
