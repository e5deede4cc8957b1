//! The controller's northbound messages: what a monitor, a client or a planner
//! exchanges with a serving controller (the drive's messages are `hal::message`).
//!
//! - [`StateSample`] (with a [`JointState`] per joint): published every cycle on
//!   `P/controller/state`;
//! - [`GoalRequest`] (with its [`WireWaypoint`]s) and [`GoalResponse`]: the command
//!   service `P/controller/command`;
//! - [`ParamRequest`] and [`ParamResponse`]: the parameter service `P/controller/param`;
//! - [`Setpoint`]: streamed setpoints on `P/controller/setpoint`.
//!
//! All are `#[repr(C)]`, `Copy` and free of pointers, each with its layout version in
//! its iceoryx2 type name; `clients/python/tdc_client.py` mirrors them with `ctypes`
//! (checked by `tests/python_layout.rs`).

// The iceoryx2 derive names the trait unqualified.
#[cfg(feature = "iceoryx2")]
use iceoryx2::prelude::ZeroCopySend;

use hal::MAX_AXES;
use hal::message::{fixed_bytes, fixed_str};

/// Bytes of an axis name in a [`StateSample`].
pub const NAME_BYTES: usize = 16;

/// One joint of a [`StateSample`], SI (rad or m, the command's unit).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "iceoryx2", derive(iceoryx2::prelude::ZeroCopySend))]
pub struct JointState {
    pub reference: f64,
    pub position: f64,
    /// The law's estimate θ̇(k).
    pub velocity: f64,
    pub error: f64,
    pub command: f64,
    /// The time-delay estimate of eq. (8).
    pub tde: f64,
    /// The gradient estimate ε̂ (TDCGE; zero otherwise).
    pub eps_hat: f64,
    /// UTF-8, NUL-padded.
    pub name: [u8; NAME_BYTES],
}

/// What the controller publishes every cycle on `P/controller/state` for monitors
/// (`tdcctl watch`, a Foxglove bridge, a Python client): lossy, the loop never waits.
/// Layout version: the type name `tdc::StateSample.v2` (v2 added `faults` and
/// `status`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "iceoryx2", derive(iceoryx2::prelude::ZeroCopySend))]
#[cfg_attr(feature = "iceoryx2", type_name("tdc::StateSample.v2"))]
pub struct StateSample {
    /// 1, 2, 3… per published sample: a monitor counts what it missed from the gaps.
    pub seq: u64,
    /// The period index (t = cycle·L).
    pub cycle: u64,
    pub t_s: f64,
    /// The supervisor's state: 0 disabled, 1 enabling, 2 enabled, 3 stopping, 4 faulted.
    pub state: u32,
    pub axes: u32,
    /// The drive's fault bits ([`hal::Faults`]) and status bits ([`hal::Status`]) in the cycle's
    /// answer.
    pub faults: u32,
    pub status: u32,
    /// Wake-up latency, compute and exchange of the cycle, ns (zero in lockstep).
    pub wake_latency_ns: i64,
    pub compute_ns: u64,
    pub exchange_ns: u64,
    /// Overruns so far (real time).
    pub overruns: u64,
    pub joint: [JointState; MAX_AXES],
}

impl StateSample {
    pub const STATE_NAMES: [&'static str; 5] =
        ["disabled", "enabling", "enabled", "stopping", "faulted"];

    /// The supervisor state's name, `"?"` for a value this build does not know.
    pub fn state_name(&self) -> &'static str {
        Self::STATE_NAMES
            .get(self.state as usize)
            .copied()
            .unwrap_or("?")
    }
}

impl Default for StateSample {
    fn default() -> Self {
        Self {
            seq: 0,
            cycle: 0,
            t_s: 0.0,
            state: 0,
            axes: 0,
            faults: 0,
            status: 0,
            wake_latency_ns: 0,
            compute_ns: 0,
            exchange_ns: 0,
            overruns: 0,
            joint: [JointState::default(); MAX_AXES],
        }
    }
}

/// Waypoints one [`GoalRequest`] carries.
pub const GOAL_WAYPOINTS: usize = 16;
/// Bytes of a [`GoalResponse`]'s reason.
pub const REASON_BYTES: usize = 200;

/// One waypoint of a goal: a time from the goal's start and per axis a position, and,
/// if `has & 1`, velocities, if `has & 2`, accelerations (SI).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "iceoryx2", derive(iceoryx2::prelude::ZeroCopySend))]
pub struct WireWaypoint {
    pub t_s: f64,
    pub has: u32,
    pub reserved: u32,
    pub pos: [f64; MAX_AXES],
    pub vel: [f64; MAX_AXES],
    pub acc: [f64; MAX_AXES],
}

/// A request to the controller's command service `P/controller/command`
/// (`tdc::GoalRequest.v2`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "iceoryx2", derive(iceoryx2::prelude::ZeroCopySend))]
#[cfg_attr(feature = "iceoryx2", type_name("tdc::GoalRequest.v2"))]
pub struct GoalRequest {
    /// [`GoalRequest::FOLLOW`] (the waypoints, preempting any goal running) or
    /// [`GoalRequest::STOP`] (a controlled stop, then hold).
    pub kind: u32,
    /// Waypoints used, 1 to [`GOAL_WAYPOINTS`] (FOLLOW).
    pub count: u32,
    /// The client's id of the goal, echoed in every response.
    pub goal: u64,
    /// The joints the waypoints give (FOLLOW, STREAM): must be the controller's.
    pub axes: u32,
    /// FOLLOW: this message's index among the trajectory's parts, 0 to `parts - 1`
    /// (a long trajectory in several messages, all under the same goal id from the
    /// same client, sent in order; each part but the last is answered
    /// [`GoalResponse::PART`], and the trajectory runs only once its last part came).
    pub part: u32,
    /// FOLLOW: how many parts the trajectory has, 1 to [`GoalRequest::MAX_PARTS`]
    /// (1: the only part); the same in every part.
    pub parts: u32,
    pub reserved: u32,
    pub waypoints: [WireWaypoint; GOAL_WAYPOINTS],
}

impl GoalRequest {
    pub const FOLLOW: u32 = 1;
    pub const STOP: u32 = 2;
    /// Streamed setpoints on `P/controller/setpoint` ([`Setpoint`]), at the control
    /// rate, under this goal id: accepted, then held until preempted or stopped; a gap
    /// longer than `controller.setpoint_timeout_s` ends it in a controlled stop.
    pub const STREAM: u32 = 3;
    /// Waypoints of one trajectory over all its parts, at most.
    pub const MAX_WAYPOINTS: usize = 4096;
    /// Parts of one trajectory, at most (its waypoints in full messages).
    pub const MAX_PARTS: u32 = Self::MAX_WAYPOINTS.div_ceil(GOAL_WAYPOINTS) as u32;

    /// An empty request of `kind`.
    pub fn new(kind: u32, goal: u64, axes: usize) -> Self {
        Self {
            kind,
            count: 0,
            goal,
            axes: axes as u32,
            part: 0,
            parts: 1,
            reserved: 0,
            waypoints: [WireWaypoint::default(); GOAL_WAYPOINTS],
        }
    }
}

/// A response of the command service (`tdc::GoalResponse.v1`): a FOLLOW gets
/// `accepted` or `refused`, then one of `succeeded`, `aborted`, `preempted`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "iceoryx2", derive(iceoryx2::prelude::ZeroCopySend))]
#[cfg_attr(feature = "iceoryx2", type_name("tdc::GoalResponse.v1"))]
pub struct GoalResponse {
    pub goal: u64,
    /// One of the `GoalResponse` result constants.
    pub result: u32,
    pub reserved: u32,
    /// The period it happened at (accepted: the goal's first).
    pub cycle: u64,
    /// Why (refused, aborted), UTF-8, NUL-padded.
    pub reason: [u8; REASON_BYTES],
}

impl GoalResponse {
    pub const ACCEPTED: u32 = 1;
    pub const REFUSED: u32 = 2;
    pub const SUCCEEDED: u32 = 3;
    pub const ABORTED: u32 = 4;
    pub const PREEMPTED: u32 = 5;
    /// A STOP done: at rest, holding.
    pub const STOPPED: u32 = 6;
    /// A part of a trajectory taken; the next part is awaited.
    pub const PART: u32 = 7;

    pub fn new(goal: u64, result: u32, cycle: u64, reason: &str) -> Self {
        Self {
            goal,
            result,
            reserved: 0,
            cycle,
            reason: fixed_bytes(reason),
        }
    }

    pub fn result_name(&self) -> &'static str {
        match self.result {
            Self::ACCEPTED => "accepted",
            Self::REFUSED => "refused",
            Self::SUCCEEDED => "succeeded",
            Self::ABORTED => "aborted",
            Self::PREEMPTED => "preempted",
            Self::STOPPED => "stopped",
            Self::PART => "part",
            _ => "?",
        }
    }

    pub fn reason(&self) -> &str {
        fixed_str(&self.reason)
    }

    /// Whether no further response follows for its request.
    pub fn is_final(&self) -> bool {
        self.result != Self::ACCEPTED
    }
}

/// Bytes of a [`ParamRequest`]'s argument.
pub const ARG_BYTES: usize = 256;
/// Bytes of a [`ParamResponse`]'s text.
pub const TEXT_BYTES: usize = 2048;

/// A request to the controller's parameter service `P/controller/param`
/// (`tdc::ParamRequest.v1`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "iceoryx2", derive(iceoryx2::prelude::ZeroCopySend))]
#[cfg_attr(feature = "iceoryx2", type_name("tdc::ParamRequest.v1"))]
pub struct ParamRequest {
    /// One of the `ParamRequest` operation constants.
    pub op: u32,
    pub reserved: u32,
    /// The client's id, echoed.
    pub id: u64,
    /// GET: the dotted key; SET: `key=value` (as `--set` takes it). UTF-8, NUL-padded.
    pub arg: [u8; ARG_BYTES],
}

impl ParamRequest {
    /// The effective value of a key.
    pub const GET: u32 = 1;
    /// One more `--set`, validated as the command line's, applied at a cycle boundary.
    pub const SET: u32 = 2;
    /// The supervisor, the effective preset's digest, uptime, cycles, timing, faults.
    pub const STATUS: u32 = 3;
    /// Clears a latched fault (faulted → disabled).
    pub const RESET: u32 = 4;
    /// A new session with the drive, enabled, holding (disabled → enabled).
    pub const ENABLE: u32 = 5;

    pub fn new(op: u32, id: u64, arg: &str) -> Self {
        Self {
            op,
            reserved: 0,
            id,
            arg: fixed_bytes(arg),
        }
    }

    pub fn arg(&self) -> &str {
        fixed_str(&self.arg)
    }
}

/// The answer of the parameter service (`tdc::ParamResponse.v1`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "iceoryx2", derive(iceoryx2::prelude::ZeroCopySend))]
#[cfg_attr(feature = "iceoryx2", type_name("tdc::ParamResponse.v1"))]
pub struct ParamResponse {
    pub id: u64,
    /// [`ParamResponse::OK`] or [`ParamResponse::REFUSED`].
    pub result: u32,
    pub reserved: u32,
    /// SET, RESET, ENABLE: the period from which it holds; GET, STATUS: the latest.
    pub cycle: u64,
    /// GET: the value (TOML); SET: `key=value`; STATUS: a JSON object; REFUSED: why.
    pub text: [u8; TEXT_BYTES],
}

impl ParamResponse {
    pub const OK: u32 = 1;
    pub const REFUSED: u32 = 2;

    pub fn new(id: u64, result: u32, cycle: u64, text: &str) -> Self {
        Self {
            id,
            result,
            reserved: 0,
            cycle,
            text: fixed_bytes(text),
        }
    }

    pub fn text(&self) -> &str {
        fixed_str(&self.text)
    }
}

/// One streamed setpoint on `P/controller/setpoint` (`tdc::Setpoint.v1`), for the
/// STREAM goal `goal`: the reference of the next cycle, SI.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "iceoryx2", derive(iceoryx2::prelude::ZeroCopySend))]
#[cfg_attr(feature = "iceoryx2", type_name("tdc::Setpoint.v1"))]
pub struct Setpoint {
    /// 1, 2, 3… per setpoint of the goal.
    pub seq: u64,
    /// The STREAM goal's id.
    pub goal: u64,
    pub axes: u32,
    pub reserved: u32,
    pub pos: [f64; MAX_AXES],
    pub vel: [f64; MAX_AXES],
    pub acc: [f64; MAX_AXES],
}

// The layouts the Python client mirrors (`tests/python_layout.rs` checks every field).
const _: () = assert!(core::mem::size_of::<JointState>() == 7 * 8 + NAME_BYTES);
const _: () = assert!(core::mem::size_of::<StateSample>() == 72 + MAX_AXES * 72);
const _: () = assert!(core::mem::size_of::<WireWaypoint>() == 16 + 3 * 8 * MAX_AXES);
const _: () = assert!(core::mem::size_of::<GoalRequest>() == 32 + GOAL_WAYPOINTS * 160);
const _: () = assert!(core::mem::size_of::<GoalResponse>() == 24 + REASON_BYTES);
const _: () = assert!(core::mem::size_of::<ParamRequest>() == 16 + ARG_BYTES);
const _: () = assert!(core::mem::size_of::<ParamResponse>() == 24 + TEXT_BYTES);
const _: () = assert!(core::mem::size_of::<Setpoint>() == 24 + 3 * 8 * MAX_AXES);
const _: () = assert!(core::mem::align_of::<StateSample>() == 8);
const _: () = assert!(core::mem::align_of::<GoalRequest>() == 8);
