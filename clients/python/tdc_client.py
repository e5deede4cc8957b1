#!/usr/bin/env python3
"""A Python client of a serving TDC controller, over iceoryx2 shared memory.

The controller (``controller --serve --backend iceoryx2``) offers two services on its
service prefix ``P`` (see docs/service.md):

- ``P/controller/state``: publish-subscribe, one ``StateSample`` per control cycle;
  lossy (no history, a slow subscriber's oldest sample is overwritten), monitors poll.
- ``P/controller/command``: request-response, a ``GoalRequest`` answered by a stream
  of ``GoalResponse`` on the same request (``accepted`` or ``refused``, then
  ``succeeded``, ``aborted`` or ``preempted``).

This module mirrors the wire types of ``api/src/message.rs`` with ``ctypes`` and wraps
the two services in a small :class:`TdcClient`. Run as a script it is an example::

    python tdc_client.py --service-prefix P [--watch-s 1.0] \\
        [--move-to q1,q2,q3 [--duration-s 2.0]] [--json]

It watches the state stream for ``--watch-s`` seconds, prints the latest sample and
the samples it counted and lost (gaps in ``seq``), then, with ``--move-to``, sends a
move goal (one waypoint at ``t = duration`` with the target positions, at rest) and
prints each response until the goal ends. Exit codes are those of ``tdcctl move``:
0 succeeded, 1 refused, 2 aborted, 3 preempted, 4 nothing done (no controller, no
answer in time, a bad argument).

Requires the ``iceoryx2`` package of the same release as the Rust side:
``pip install iceoryx2==0.10.0``.

How the bindings are fitted to the Rust side:

- A payload type's iceoryx2 name comes from a ``type_name()`` static method on the
  ``ctypes.Structure`` (``iceoryx2.get_type_name`` calls it; without it the class
  name would be used). It must equal the Rust ``#[type_name("...")]`` string, and
  ``ctypes.sizeof``/``ctypes.alignment`` must equal the Rust size and alignment, or
  opening the service fails as incompatible. The sizes are checked at import below.
- The config is ``iceoryx2.config.default()`` (the built-in defaults, like Rust's
  ``Config::default()``; ``config.global_config()`` would read a config file found on
  the machine), with ``global_cfg.prefix`` (``global`` is a Python keyword) set to
  ``tdc_<prefix>_``: that prefix is the controller's domain.
- The state service lets a subscriber borrow one sample at a time
  (``subscriber_max_borrowed_samples = 1``): every received sample is copied out and
  released with ``delete()`` before the next ``receive()`` (``s = sub.receive()`` in
  a loop would still hold the previous sample while asking for the next one).
"""

from __future__ import annotations

import argparse
import ctypes
import glob
import json
import os
import re
import signal
import sys
import time
from typing import Any, Dict, List, Optional, Sequence

# --------------------------------------------------------------------------------------
# Wire types: a field-for-field copy of api/src/message.rs (all `#[repr(C)]`).
# --------------------------------------------------------------------------------------

MAX_AXES = 6
NAME_BYTES = 16
GOAL_WAYPOINTS = 16
REASON_BYTES = 200

STATE_NAMES = ("disabled", "enabling", "enabled", "stopping", "faulted")


def fixed_str(raw: Any) -> str:
    """A NUL-padded UTF-8 byte array (``ctypes.c_uint8 * N``) as text."""
    data = bytes(raw)
    return data.split(b"\0", 1)[0].decode("utf-8", errors="replace")


def fixed_bytes(text: str, size: int) -> Any:
    """``text`` as a NUL-padded ``ctypes.c_uint8 * size`` (cut at ``size`` bytes)."""
    data = text.encode("utf-8")[:size]
    return (ctypes.c_uint8 * size)(*data)


class JointState(ctypes.Structure):
    """One joint of a :class:`StateSample`, SI (rad or m, the command's unit)."""

    _fields_ = [
        ("reference", ctypes.c_double),
        ("position", ctypes.c_double),
        ("velocity", ctypes.c_double),  # the law's estimate
        ("error", ctypes.c_double),
        ("command", ctypes.c_double),
        ("tde", ctypes.c_double),  # the time-delay estimate
        ("eps_hat", ctypes.c_double),  # the gradient estimate (TDCGE; else 0)
        ("name", ctypes.c_uint8 * NAME_BYTES),  # UTF-8, NUL-padded
    ]

    def to_dict(self) -> Dict[str, Any]:
        return {
            "name": fixed_str(self.name),
            "reference": self.reference,
            "position": self.position,
            "velocity": self.velocity,
            "error": self.error,
            "command": self.command,
            "tde": self.tde,
            "eps_hat": self.eps_hat,
        }


class StateSample(ctypes.Structure):
    """What the controller publishes every cycle on ``P/controller/state``."""

    _fields_ = [
        ("seq", ctypes.c_uint64),  # 1, 2, 3… per published sample
        ("cycle", ctypes.c_uint64),  # the period index (t = cycle·L)
        ("t_s", ctypes.c_double),
        ("state", ctypes.c_uint32),  # index into STATE_NAMES
        ("axes", ctypes.c_uint32),  # joints in use
        ("faults", ctypes.c_uint32),  # the drive's fault bits in the cycle's answer
        ("status", ctypes.c_uint32),  # the drive's status bits
        ("wake_latency_ns", ctypes.c_int64),
        ("compute_ns", ctypes.c_uint64),
        ("exchange_ns", ctypes.c_uint64),
        ("overruns", ctypes.c_uint64),
        ("joint", JointState * MAX_AXES),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name: the Rust `#[type_name]`, with the layout version."""
        return "tdc::StateSample.v2"

    def state_name(self) -> str:
        return STATE_NAMES[self.state] if self.state < len(STATE_NAMES) else "?"

    def joints(self) -> List[JointState]:
        return list(self.joint[: min(self.axes, MAX_AXES)])

    def to_dict(self) -> Dict[str, Any]:
        return {
            "seq": self.seq,
            "cycle": self.cycle,
            "t_s": self.t_s,
            "state": self.state_name(),
            "axes": self.axes,
            "faults": self.faults,
            "status": self.status,
            "wake_latency_ns": self.wake_latency_ns,
            "compute_ns": self.compute_ns,
            "exchange_ns": self.exchange_ns,
            "overruns": self.overruns,
            "joints": [j.to_dict() for j in self.joints()],
        }


class WireWaypoint(ctypes.Structure):
    """One waypoint of a goal: a time from the goal's start, per axis a position and,
    if ``has & HAS_VEL``, velocities, if ``has & HAS_ACC``, accelerations (SI)."""

    HAS_VEL = 1
    HAS_ACC = 2

    _fields_ = [
        ("t_s", ctypes.c_double),
        ("has", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("pos", ctypes.c_double * MAX_AXES),
        ("vel", ctypes.c_double * MAX_AXES),
        ("acc", ctypes.c_double * MAX_AXES),
    ]


class GoalRequest(ctypes.Structure):
    """A request to ``P/controller/command``."""

    FOLLOW = 1
    STOP = 2

    _fields_ = [
        ("kind", ctypes.c_uint32),  # FOLLOW or STOP
        ("count", ctypes.c_uint32),  # waypoints used, 1 to GOAL_WAYPOINTS (FOLLOW)
        ("goal", ctypes.c_uint64),  # the client's id of the goal, echoed
        ("axes", ctypes.c_uint32),  # joints the waypoints give: the controller's
        # this message's index among the trajectory's parts, 0 to parts - 1, sent in
        # order under the same goal id; it runs only once the last part has come
        ("part", ctypes.c_uint32),
        ("parts", ctypes.c_uint32),  # how many parts: 1 to 256 (1: the only part)
        ("reserved", ctypes.c_uint32),
        ("waypoints", WireWaypoint * GOAL_WAYPOINTS),
    ]

    @staticmethod
    def type_name() -> str:
        return "tdc::GoalRequest.v2"


class GoalResponse(ctypes.Structure):
    """A response of ``P/controller/command``."""

    ACCEPTED = 1
    REFUSED = 2
    SUCCEEDED = 3
    ABORTED = 4
    PREEMPTED = 5
    STOPPED = 6  # a STOP done: at rest, holding
    PART = 7  # a part of a multi-part trajectory (not the last) taken; not sent here
    NAMES = {1: "accepted", 2: "refused", 3: "succeeded", 4: "aborted",
             5: "preempted", 6: "stopped", 7: "part"}

    _fields_ = [
        ("goal", ctypes.c_uint64),
        ("result", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("cycle", ctypes.c_uint64),  # the period it happened at
        ("reason", ctypes.c_uint8 * REASON_BYTES),  # UTF-8, NUL-padded
    ]

    @staticmethod
    def type_name() -> str:
        return "tdc::GoalResponse.v1"

    def result_name(self) -> str:
        return self.NAMES.get(self.result, "?")

    def reason_text(self) -> str:
        return fixed_str(self.reason)

    def is_final(self) -> bool:
        """Whether no further response follows for its goal."""
        return self.result != self.ACCEPTED

    def to_dict(self) -> Dict[str, Any]:
        return {"goal": self.goal, "result": self.result_name(), "cycle": self.cycle,
                "reason": self.reason_text()}


# Sizes and alignments worked out by hand from the Rust layouts (x86-64 and aarch64:
# u64/f64 aligned to 8). A mismatch would make iceoryx2 refuse the services.
_LAYOUT = {
    JointState: (7 * 8 + NAME_BYTES, 8),  # 72
    StateSample: (2 * 8 + 8 + 4 * 4 + 4 * 8 + MAX_AXES * 72, 8),  # 504
    WireWaypoint: (8 + 2 * 4 + 3 * MAX_AXES * 8, 8),  # 160
    GoalRequest: (2 * 4 + 8 + 4 * 4 + GOAL_WAYPOINTS * 160, 8),  # 2592
    GoalResponse: (8 + 2 * 4 + 8 + REASON_BYTES, 8),  # 224
}
for _t, (_size, _align) in _LAYOUT.items():
    assert (ctypes.sizeof(_t), ctypes.alignment(_t)) == (_size, _align), (
        f"{_t.__name__}: size {ctypes.sizeof(_t)} align {ctypes.alignment(_t)}, "
        f"the Rust layout has {_size}/{_align}"
    )

# Exit codes, as `tdcctl move`.
EXIT_SUCCEEDED, EXIT_REFUSED, EXIT_ABORTED, EXIT_PREEMPTED, EXIT_NOTHING = 0, 1, 2, 3, 4
_EXIT_OF = {GoalResponse.SUCCEEDED: EXIT_SUCCEEDED, GoalResponse.STOPPED: EXIT_SUCCEEDED,
            GoalResponse.REFUSED: EXIT_REFUSED, GoalResponse.ABORTED: EXIT_ABORTED,
            GoalResponse.PREEMPTED: EXIT_PREEMPTED}

# The Rust side's settings (api/src/ipc/stream.rs, api/src/ipc/command.rs).
STATE_SETTINGS = {"max_publishers": 1, "max_subscribers": 8, "history_size": 0,
                  "subscriber_max_buffer_size": 256, "has_safe_overflow": True}
COMMAND_MAX_SERVERS = 1

_PREFIX = re.compile(r"^[A-Za-z0-9_-]{1,48}$")


class TdcError(Exception):
    """Nothing could be done (no controller, a refused service, no answer)."""


# --------------------------------------------------------------------------------------
# The client
# --------------------------------------------------------------------------------------


class TdcClient:
    """A node on a controller's prefix with its state subscriber and command client.

    Use it as a context manager: :meth:`close` releases the ports and the node, which
    removes every file this process made in ``/dev/shm`` and ``/tmp/iceoryx2``.
    """

    def __init__(self, service_prefix: str, node_name: str = "tdc-py-client") -> None:
        import iceoryx2 as iox2  # imported here so that --help works without it

        if not _PREFIX.match(service_prefix):
            raise TdcError(f"service prefix {service_prefix!r}: must be 1 to 48 "
                           "characters of [A-Za-z0-9_-]")
        self.iox2 = iox2
        self.prefix = service_prefix
        self.file_prefix = f"tdc_{service_prefix}_"
        # Defaults, not a config file found on the machine: both sides must agree.
        self.config = iox2.config.default()
        self.config.global_cfg.prefix = iox2.FileName.new(self.file_prefix)
        self.node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(node_name))
            .config(self.config)
            # Leave SIGINT/SIGTERM to Python (KeyboardInterrupt), as the Rust side
            # leaves them to the application.
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        self._state_service: Any = None
        self._subscriber: Any = None
        self._command_service: Any = None
        self._client: Any = None
        self._pending: Any = None
        self.samples = 0
        self.lost = 0
        self._last_seq: Optional[int] = None
        self.latest: Optional[StateSample] = None

    def __enter__(self) -> "TdcClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- the state stream --------------------------------------------------------------

    def open_state(self) -> None:
        """Subscribes to ``P/controller/state`` (opened, never created: a missing
        service means no controller)."""
        iox2 = self.iox2
        name = f"{self.prefix}/controller/state"
        try:
            self._state_service = (
                self.node.service_builder(iox2.ServiceName.new(name))
                .publish_subscribe(StateSample)
                .open()
            )
        except iox2.PublishSubscribeOpenError as e:
            raise TdcError(f"{name}: cannot open the state stream ({e}): is a "
                           f"controller serving on service prefix {self.prefix}?") from e
        c = self._state_service.static_config
        found = {k: getattr(c, k) for k in STATE_SETTINGS}
        if found != STATE_SETTINGS:
            raise TdcError(f"{name}: made with other settings than the controller's: "
                           f"{found}")
        try:
            self._subscriber = self._state_service.subscriber_builder().create()
        except iox2.SubscriberCreateError as e:
            raise TdcError(f"{name}: cannot subscribe ({e}): at most "
                           f"{STATE_SETTINGS['max_subscribers']} monitors at once") from e

    def poll_state(self) -> int:
        """Reads every sample waiting; returns how many. Updates :attr:`latest`,
        :attr:`samples` and :attr:`lost` (the gaps in ``seq``)."""
        n = 0
        while True:
            sample = self._subscriber.receive()
            if sample is None:
                return n
            try:
                s = StateSample()
                ctypes.memmove(ctypes.byref(s), sample.payload_ptr, ctypes.sizeof(s))
            finally:
                sample.delete()  # one borrowed sample at a time: release it now
            if self._last_seq is not None and s.seq > self._last_seq + 1:
                self.lost += s.seq - self._last_seq - 1
            self._last_seq = s.seq
            self.latest = s
            self.samples += 1
            n += 1

    def watch(self, seconds: float, poll_s: float = 0.005,
              first_sample_timeout_s: float = 2.0) -> Optional[StateSample]:
        """Polls the state stream for ``seconds`` (and up to
        ``first_sample_timeout_s`` in all for a first sample); the latest sample."""
        start = time.monotonic()
        while True:
            self.poll_state()
            elapsed = time.monotonic() - start
            if elapsed >= seconds and (self.latest is not None
                                       or elapsed >= first_sample_timeout_s):
                return self.latest
            time.sleep(poll_s)

    # -- goals ------------------------------------------------------------------------

    def open_command(self) -> None:
        """Opens ``P/controller/command`` as a client (refused if no controller
        serves it)."""
        iox2 = self.iox2
        name = f"{self.prefix}/controller/command"
        try:
            self._command_service = (
                self.node.service_builder(iox2.ServiceName.new(name))
                .request_response(GoalRequest, GoalResponse)
                .open()
            )
        except iox2.RequestResponseOpenError as e:
            raise TdcError(f"{name}: cannot open the command service ({e}): is the "
                           f"controller on {self.prefix} running with --serve?") from e
        if self._command_service.static_config.max_servers != COMMAND_MAX_SERVERS:
            raise TdcError(f"{name}: made with other settings than the controller's")
        if self._command_service.dynamic_config.number_of_servers == 0:
            raise TdcError(f"no controller serves goals on service prefix {self.prefix} "
                           "(is it running with --serve?)")
        try:
            self._client = self._command_service.client_builder().create()
        except iox2.ClientCreateError as e:
            raise TdcError(f"{name}: cannot create a client ({e}): at most 4 "
                           "clients at once") from e

    def send_goal(self, request: GoalRequest) -> None:
        """Sends ``request``; its responses come from :meth:`next_response`."""
        if self._pending is not None:
            self._pending.delete()
        self._pending = self._client.send_copy(request)

    def next_response(self) -> Optional[GoalResponse]:
        """The next response of the goal sent, if one has come (never waits)."""
        response = self._pending.receive()
        if response is None:
            return None
        try:
            r = GoalResponse()
            ctypes.memmove(ctypes.byref(r), response.payload_ptr, ctypes.sizeof(r))
        finally:
            response.delete()
        return r

    def goal_connected(self) -> bool:
        """Whether the controller still holds the goal's request (it has not ended)."""
        return bool(self._pending.is_connected)

    # -- the end ----------------------------------------------------------------------

    def close(self) -> None:
        """Releases the ports, the services and the node, in this order; then, if no
        node is left on the prefix, iceoryx2's node counter segment (as the Rust side's
        ``Domain`` does: no node removes it)."""
        for attr in ("_pending", "_client", "_subscriber"):
            port = getattr(self, attr)
            if port is not None:
                port.delete()
                setattr(self, attr, None)
        self._command_service = None
        self._state_service = None
        if getattr(self, "node", None) is None:
            return
        self.node = None  # the last reference: the node's files go
        try:
            left = self.iox2.Node.list(self.iox2.ServiceType.Ipc, self.config)
        except Exception:  # noqa: BLE001 - best effort; a controller removes it anyway
            return
        if not left:
            suffix = self.config.global_cfg.node.global_mgmt_suffix.to_string()
            for path in glob.glob(f"/dev/shm/{glob.escape(self.file_prefix)}*{suffix}"):
                try:
                    os.unlink(path)
                except OSError:
                    pass


def move_request(goal: int, target: Sequence[float], duration_s: float) -> GoalRequest:
    """A FOLLOW goal: one waypoint at ``duration_s`` with the ``target`` positions, at
    rest (velocities given, zero)."""
    request = GoalRequest()  # ctypes zero-fills everything
    request.kind = GoalRequest.FOLLOW
    request.count = 1
    request.goal = goal
    request.axes = len(target)
    request.part = 0
    request.parts = 1
    w = request.waypoints[0]
    w.t_s = duration_s
    w.has = WireWaypoint.HAS_VEL
    for i, q in enumerate(target):
        w.pos[i] = q
        w.vel[i] = 0.0
    return request


# --------------------------------------------------------------------------------------
# The example
# --------------------------------------------------------------------------------------


def state_line(s: StateSample, samples: int, lost: int) -> str:
    head = (f"cycle {s.cycle}  t {s.t_s:.3f} s  {s.state_name()}  overruns {s.overruns}"
            f"  samples {samples}  lost {lost}")
    rows = [f"  {fixed_str(j.name):<10} reference {j.reference:+.6f}  position "
            f"{j.position:+.6f}  error {j.error:+.3e}  command {j.command:+.4f}"
            for j in s.joints()]
    return "\n".join([head] + rows)


def response_line(r: GoalResponse) -> str:
    reason = r.reason_text()
    return f"{r.result_name()} at cycle {r.cycle}" + (f": {reason}" if reason else "")


def parse_positions(text: str) -> List[float]:
    try:
        values = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: comma-separated numbers") from None
    if not values or any(v != v or v in (float("inf"), float("-inf")) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: every position must be finite")
    if len(values) > MAX_AXES:
        raise argparse.ArgumentTypeError(f"{text!r}: at most {MAX_AXES} positions")
    return values


def run(args: argparse.Namespace, report: Dict[str, Any]) -> int:
    out = (lambda *a: None) if args.json else print
    with TdcClient(args.service_prefix) as tdc:
        tdc.open_state()
        latest = tdc.watch(args.watch_s)
        report["samples"], report["lost"] = tdc.samples, tdc.lost
        if latest is None:
            raise TdcError("no controller published its state on service prefix "
                           f"{args.service_prefix} within {max(args.watch_s, 2.0)} s")
        report["state"] = latest.to_dict()
        out(state_line(latest, tdc.samples, tdc.lost))
        if args.move_to is None:
            return EXIT_SUCCEEDED

        # One position per joint of this controller: a joint left out would go to 0.
        if len(args.move_to) != latest.axes:
            names = ", ".join(fixed_str(j.name) for j in latest.joints())
            raise TdcError(f"--move-to gives {len(args.move_to)} positions: the "
                           f"controller on {args.service_prefix} has {latest.axes} "
                           f"joints ({names})")
        tdc.open_command()
        goal = os.getpid()
        report["goal"], report["target"] = goal, args.move_to
        tdc.send_goal(move_request(goal, args.move_to, args.duration_s))
        out(f"goal {goal} sent: {args.move_to} in {args.duration_s} s")

        sent = time.monotonic()
        answered = False
        deadline = sent + args.duration_s + 10.0
        while True:
            # Keep reading the state stream meanwhile: the last state is the end's.
            tdc.poll_state()
            r = tdc.next_response()
            if r is None and not tdc.goal_connected():
                r = tdc.next_response()  # a final response sent just before it let go
                if r is None:
                    raise TdcError("the controller ended the goal without a result "
                                   "(it stopped?)")
            if r is not None:
                answered = True
                report["responses"].append(r.to_dict())
                out(response_line(r))
                if r.goal != goal:
                    out(f"(a response for goal {r.goal}, not {goal})")
                if r.is_final():
                    break
            now = time.monotonic()
            if not answered and now - sent >= 5.0:
                raise TdcError("the controller did not answer within 5 s (is it "
                               "running?)")
            if now >= deadline:
                raise TdcError(f"no final response within {args.duration_s + 10.0} s")
            if r is None:
                time.sleep(0.005)
        tdc.poll_state()
        report["samples"], report["lost"] = tdc.samples, tdc.lost
        if tdc.latest is not None:
            report["state"] = tdc.latest.to_dict()
            out(state_line(tdc.latest, tdc.samples, tdc.lost))
        return _EXIT_OF.get(r.result, EXIT_REFUSED)


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(
        description="Watch a serving TDC controller's state and send it a move goal "
                    "(iceoryx2).")
    parser.add_argument("--service-prefix", default="tdc",
                        help="the controller's service prefix (default: tdc)")
    parser.add_argument("--watch-s", type=float, default=1.0,
                        help="how long to read the state stream first, s (default 1)")
    parser.add_argument("--move-to", type=parse_positions, metavar="Q1,Q2,...",
                        help="move every joint to these positions (SI), one per joint "
                             "(--move-to=-0.1,... for a negative first value)")
    parser.add_argument("--duration-s", type=float, default=2.0,
                        help="the move's duration, s (default 2)")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object at the end instead of text")
    args = parser.parse_args(argv)
    if not (0.0 <= args.watch_s <= 3600.0):
        parser.error(f"--watch-s {args.watch_s}: must be in [0, 3600]")
    if not (0.0 < args.duration_s <= 3600.0):
        parser.error(f"--duration-s {args.duration_s}: must be in (0, 3600]")

    # SIGINT and SIGTERM unwind (KeyboardInterrupt), so that the node's files are
    # removed; SIGINT too when started in the background of a script, where it comes
    # ignored (as the Rust binaries, which install their handler whatever they inherit).
    def _terminate(signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _terminate)

    report: Dict[str, Any] = {"service_prefix": args.service_prefix, "samples": 0,
                              "lost": 0, "state": None, "responses": []}
    try:
        code = run(args, report)
    except TdcError as e:
        report["error"] = str(e)
        code = EXIT_NOTHING
        print(f"error: {e}", file=sys.stderr)
    except KeyboardInterrupt:
        report["error"] = "interrupted"
        code = 130
        print("interrupted", file=sys.stderr)
    report["exit_code"] = code
    if args.json:
        print(json.dumps(report))
    return code


if __name__ == "__main__":
    sys.exit(main())
