//! The supervisor: the controller's named states, the only ways between them, and the
//! log of every transition with its cause.
//!
//! ```text
//!  Disabled ──enable──▶ Enabling ──drive reports enabled──▶ Enabled
//!     ▲                    │                                 │   │
//!     │ reset              │ any fault                       │   │ stop request,
//!     │                    ▼                                 │   │ controlled-stop trip
//!  Faulted ◀──────── immediate safe output ◀─────────────────┘   ▼
//!     ▲                                                       Stopping
//!     └──── at rest after a trip, or a fault while stopping ──────┘
//!                 (at rest after a stop request: back to Disabled)
//! ```
//!
//! A fault is latched in `Faulted` with its cause until [`Supervisor::reset`], which
//! only a disabled drive allows; nothing moves again before a new
//! [`Supervisor::enable`] (and, on the drive, a new session: its faults latch until
//! then too). A restarted controller begins `Disabled`. `Copy`, allocation-free: the
//! loop drives it.

use hal::HalError;
use hal::message::{Faults, WireDeviceError};

use crate::envelope::{Reaction, Trip};

/// The supervisor's states.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum State {
    /// The drive is not commanded (before the first command, after a clean end).
    #[default]
    Disabled,
    /// The enabling command has gone out; the drive has not yet reported enabled.
    Enabling,
    /// Tracking the reference.
    Enabled,
    /// A controlled stop is under way: the reference decelerates to rest.
    Stopping,
    /// A fault is latched; the drive holds its safe output.
    Faulted,
}

impl State {
    /// The state's number on the state stream (`api::StateSample::state`).
    pub const fn code(self) -> u32 {
        match self {
            Self::Disabled => 0,
            Self::Enabling => 1,
            Self::Enabled => 2,
            Self::Stopping => 3,
            Self::Faulted => 4,
        }
    }

    pub const fn name(self) -> &'static str {
        match self {
            Self::Disabled => "disabled",
            Self::Enabling => "enabling",
            Self::Enabled => "enabled",
            Self::Stopping => "stopping",
            Self::Faulted => "faulted",
        }
    }
}

/// Why a transition happened. `Copy`: made on the real-time path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Cause {
    /// The run commanded the drive on.
    Enable,
    /// The drive's feedback reports it enabled.
    DriveEnabled,
    /// The drive answered the enabling command without enabling.
    NotEnabled,
    /// The drive's enable went on past the agreed `drive.enable_timeout_ms`.
    EnableTimeout { periods: u64 },
    /// The envelope tripped, with the reaction taken.
    Trip(Trip, Reaction),
    /// The drive reported a fault.
    DriveFault {
        faults: Faults,
        error: WireDeviceError,
    },
    /// The exchange with the drive failed (silent, gone, malformed feedback).
    Exchange(HalError),
    /// The emergency stop.
    EmergencyStop,
    /// A stop was asked for (Ctrl-C, SIGTERM): a controlled stop.
    StopRequest,
    /// A stop was asked for while the drive's enable was under way: nothing had
    /// moved, the drive is disabled at once.
    StopBeforeMotion,
    /// A client asked the serving controller to stop its motion: a controlled stop,
    /// then it holds (enabled).
    Halt,
    /// A goal of the serving controller broke its path or goal tolerance: a controlled
    /// stop, then it holds (enabled); not a fault.
    GoalAborted(Trip),
    /// A serving controller's controlled stop has brought the reference to rest: it
    /// holds there.
    Holding,
    /// The controlled stop has held every axis at rest.
    AtRest,
    /// Every requested cycle ran; the drive disabled.
    Completed,
    /// The recording could not be written.
    RecordingFailed,
    /// A cycle overran under `runtime.overrun = "stop"`.
    Overrun { late_ns: u64 },
    /// An explicit reset of a latched fault.
    Reset,
    /// A serving controller's enable could not open a new session: the drive gone or
    /// refusing the handshake (the enable's answer says why).
    SessionRefused,
}

impl core::fmt::Display for Cause {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Enable => f.write_str("enable"),
            Self::DriveEnabled => f.write_str("the drive reports enabled"),
            Self::NotEnabled => f.write_str("the drive did not enable on the enabling command"),
            Self::EnableTimeout { periods } => write!(
                f,
                "the drive still enabling after {periods} periods, past drive.enable_timeout_ms"
            ),
            Self::Trip(t, r) => write!(f, "envelope: {t}: {}", r.name()),
            Self::DriveFault { faults, error } if error.is_none() => {
                write!(f, "drive fault: {faults}")
            }
            Self::DriveFault { faults, error } => write!(f, "drive fault: {faults} ({error})"),
            Self::Exchange(e) => write!(f, "drive exchange failed: {e}"),
            Self::EmergencyStop => f.write_str("emergency stop"),
            Self::StopRequest => f.write_str("stop requested: controlled stop"),
            Self::StopBeforeMotion => {
                f.write_str("stop requested while the drive was enabling: disabled, nothing moved")
            }
            Self::Halt => f.write_str("a client asked to stop: controlled stop, then hold"),
            Self::GoalAborted(t) => write!(f, "goal aborted: {t}: controlled stop, then hold"),
            Self::Holding => f.write_str("at rest: holding"),
            Self::AtRest => f.write_str("at rest: drive disabled"),
            Self::Completed => f.write_str("completed: drive disabled"),
            Self::RecordingFailed => f.write_str("the recording could not be written"),
            Self::Overrun { late_ns } => write!(f, "overrun by {late_ns} ns"),
            Self::Reset => f.write_str("reset"),
            Self::SessionRefused => f.write_str(
                "an enable could not open a new session (its answer says why): reset, then enable again",
            ),
        }
    }
}

/// One transition, as the log, the recording and the summary keep it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    /// The cycle it happened in (the trajectory's period index).
    pub cycle: u64,
    pub t_s: f64,
    pub from: State,
    pub to: State,
    pub cause: Cause,
}

/// A transition the state machine does not allow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("{what} is not allowed while {}", state.name())]
pub struct Refused {
    pub what: &'static str,
    pub state: State,
}

/// Transitions kept for the summary (a run has a handful; more are counted).
pub const KEPT: usize = 16;

/// The state machine and the log of its transitions.
#[derive(Debug, Clone, Copy)]
pub struct Supervisor {
    state: State,
    /// The cause that latched the fault (or began the stop), kept until reset.
    latched: Option<Cause>,
    log: [Option<Transition>; KEPT],
    /// Transitions made (may exceed [`KEPT`]).
    count: usize,
    /// The index (over all transitions made) of the next one [`Supervisor::pop_new`]
    /// hands out.
    next_unread: usize,
    /// Transitions dropped from the log before they were taken.
    dropped: usize,
}

impl Default for Supervisor {
    fn default() -> Self {
        Self::new()
    }
}

impl Supervisor {
    pub const fn new() -> Self {
        Self {
            state: State::Disabled,
            latched: None,
            log: [None; KEPT],
            count: 0,
            next_unread: 0,
            dropped: 0,
        }
    }

    pub fn state(&self) -> State {
        self.state
    }

    /// The latched fault (in `Faulted`) or the cause of the stop under way.
    pub fn latched(&self) -> Option<&Cause> {
        self.latched.as_ref()
    }

    /// Whether commands may move the drive (enabling, enabled or stopping).
    pub fn commanding(&self) -> bool {
        matches!(
            self.state,
            State::Enabling | State::Enabled | State::Stopping
        )
    }

    fn go(&mut self, to: State, cause: Cause, cycle: u64, t_s: f64) {
        let t = Transition {
            cycle,
            t_s,
            from: self.state,
            to,
            cause,
        };
        if self.count < KEPT {
            self.log[self.count] = Some(t);
        } else {
            // Keep the first ones (how it began) and the last (how it ended).
            self.log.copy_within(KEPT / 2 + 1.., KEPT / 2);
            self.log[KEPT - 1] = Some(t);
        }
        self.count += 1;
        self.state = to;
    }

    /// Disabled → Enabling: the next command enables the drive.
    pub fn enable(&mut self, cycle: u64, t_s: f64) -> Result<(), Refused> {
        if self.state != State::Disabled {
            return Err(Refused {
                what: "enable",
                state: self.state,
            });
        }
        self.go(State::Enabling, Cause::Enable, cycle, t_s);
        Ok(())
    }

    /// The drive's answer while enabling: enabled, or a fault.
    pub fn answered(&mut self, enabled: bool, cycle: u64, t_s: f64) {
        if self.state == State::Enabling {
            if enabled {
                self.go(State::Enabled, Cause::DriveEnabled, cycle, t_s);
            } else {
                self.fault(Cause::NotEnabled, cycle, t_s);
            }
        }
    }

    /// Enabled → Stopping (a controlled stop begins). A stop while stopping keeps the
    /// first cause.
    pub fn stopping(&mut self, cause: Cause, cycle: u64, t_s: f64) {
        if matches!(self.state, State::Enabling | State::Enabled) {
            self.latched = Some(cause);
            self.go(State::Stopping, cause, cycle, t_s);
        }
    }

    /// The controlled stop is at rest: Faulted if a trip began it (latched), Disabled
    /// if a stop request did.
    pub fn at_rest(&mut self, cycle: u64, t_s: f64) {
        if self.state != State::Stopping {
            return;
        }
        match self.latched {
            Some(Cause::StopRequest) | None => {
                self.latched = None;
                self.go(State::Disabled, Cause::AtRest, cycle, t_s);
            }
            Some(Cause::Halt | Cause::GoalAborted(_)) => {
                self.latched = None;
                self.go(State::Enabled, Cause::Holding, cycle, t_s);
            }
            Some(_) => self.go(State::Faulted, Cause::AtRest, cycle, t_s),
        }
    }

    /// Any state → Faulted, the cause latched. The first fault wins: one during a
    /// trip's controlled stop is the transition's cause but the trip stays latched, and
    /// one once faulted changes nothing.
    pub fn fault(&mut self, cause: Cause, cycle: u64, t_s: f64) {
        if self.state == State::Faulted {
            return;
        }
        if self.state != State::Stopping
            || matches!(
                self.latched,
                None | Some(Cause::StopRequest | Cause::Halt | Cause::GoalAborted(_))
            )
        {
            self.latched = Some(cause);
        }
        self.go(State::Faulted, cause, cycle, t_s);
    }

    /// A clean end (all cycles ran, or a stop without a fault): Disabled.
    pub fn disabled(&mut self, cause: Cause, cycle: u64, t_s: f64) {
        if matches!(
            self.state,
            State::Enabling | State::Enabled | State::Stopping
        ) {
            self.latched = None;
            self.go(State::Disabled, cause, cycle, t_s);
        }
    }

    /// Faulted → Disabled: clears the latched fault. Only with the drive disabled (the
    /// caller has sent the disabling command); motion needs a new `enable`.
    pub fn reset(&mut self, cycle: u64, t_s: f64) -> Result<(), Refused> {
        if self.state != State::Faulted {
            return Err(Refused {
                what: "reset",
                state: self.state,
            });
        }
        self.latched = None;
        self.go(State::Disabled, Cause::Reset, cycle, t_s);
        Ok(())
    }

    /// The transitions kept, oldest first.
    pub fn transitions(&self) -> impl Iterator<Item = &Transition> {
        self.log.iter().flatten()
    }

    /// How many transitions happened (more than [`KEPT`] means some were not kept).
    pub fn transition_count(&self) -> usize {
        self.count
    }

    /// The oldest transition not yet taken (for the recorder), if any. Past [`KEPT`]
    /// the log keeps the first half and the latest half; one dropped before it was
    /// taken is counted ([`Supervisor::dropped`]).
    pub fn pop_new(&mut self) -> Option<Transition> {
        if self.next_unread >= self.count {
            return None;
        }
        let slot = if self.count <= KEPT {
            self.next_unread
        } else {
            // Slots 0..KEPT/2 hold transitions 0..KEPT/2; the rest the latest ones.
            let first_late = self.count - (KEPT - KEPT / 2);
            if self.next_unread < KEPT / 2 {
                self.next_unread
            } else {
                if self.next_unread < first_late {
                    self.dropped += first_late - self.next_unread;
                    self.next_unread = first_late;
                }
                KEPT / 2 + (self.next_unread - first_late)
            }
        };
        self.next_unread += 1;
        self.log[slot]
    }

    /// Transitions dropped from the log before the recorder took them.
    pub fn dropped(&self) -> usize {
        self.dropped
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envelope::Limit;

    fn trip() -> Trip {
        Trip {
            limit: Limit::FollowingError,
            axis: 0,
            value: 0.2,
            bound: 0.1,
            cycle: 7,
        }
    }

    #[test]
    fn a_fault_latches_until_an_explicit_reset_and_then_needs_a_new_enable() {
        let mut s = Supervisor::new();
        assert_eq!(s.state(), State::Disabled);
        assert!(!s.commanding(), "a restarted controller does not command");
        s.enable(0, 0.0).expect("from disabled");
        s.answered(true, 0, 0.0);
        assert_eq!(s.state(), State::Enabled);
        s.stopping(Cause::Trip(trip(), Reaction::ControlledStop), 7, 0.007);
        assert_eq!(s.state(), State::Stopping);
        s.at_rest(300, 0.3);
        assert_eq!(s.state(), State::Faulted, "a trip's stop ends latched");
        assert!(matches!(s.latched(), Some(Cause::Trip(..))));
        // Nothing but a reset leaves Faulted.
        assert_eq!(
            s.enable(301, 0.301),
            Err(Refused {
                what: "enable",
                state: State::Faulted
            })
        );
        s.fault(Cause::EmergencyStop, 302, 0.302);
        assert!(
            matches!(s.latched(), Some(Cause::Trip(..))),
            "the first fault stays latched"
        );
        s.reset(303, 0.303).expect("from faulted");
        assert_eq!((s.state(), s.latched()), (State::Disabled, None));
        assert!(!s.commanding(), "a reset does not move anything");
        assert!(s.reset(304, 0.304).is_err(), "nothing to reset");
        let states: Vec<_> = s.transitions().map(|t| (t.from, t.to)).collect();
        assert_eq!(
            states,
            [
                (State::Disabled, State::Enabling),
                (State::Enabling, State::Enabled),
                (State::Enabled, State::Stopping),
                (State::Stopping, State::Faulted),
                (State::Faulted, State::Disabled),
            ]
        );
    }

    #[test]
    fn state_codes_are_the_state_streams() {
        for s in [
            State::Disabled,
            State::Enabling,
            State::Enabled,
            State::Stopping,
            State::Faulted,
        ] {
            assert_eq!(api::StateSample::STATE_NAMES[s.code() as usize], s.name());
        }
    }

    #[test]
    fn a_stop_request_ends_disabled_and_a_drive_that_does_not_enable_faults() {
        let mut s = Supervisor::new();
        s.enable(0, 0.0).unwrap();
        s.answered(true, 0, 0.0);
        s.stopping(Cause::StopRequest, 10, 0.01);
        s.at_rest(200, 0.2);
        assert_eq!((s.state(), s.latched()), (State::Disabled, None));

        let mut s = Supervisor::new();
        s.enable(0, 0.0).unwrap();
        s.answered(false, 0, 0.0);
        assert_eq!(s.state(), State::Faulted);
        assert_eq!(s.latched(), Some(&Cause::NotEnabled));
    }

    #[test]
    fn new_transitions_are_taken_once_in_order_and_the_log_keeps_both_ends() {
        let mut s = Supervisor::new();
        s.enable(0, 0.0).unwrap();
        s.answered(true, 0, 0.0);
        assert_eq!(s.pop_new().map(|t| t.to), Some(State::Enabling));
        assert_eq!(s.pop_new().map(|t| t.to), Some(State::Enabled));
        assert_eq!(s.pop_new(), None);
        for k in 0..40 {
            s.fault(Cause::EmergencyStop, k, 0.0);
            s.reset(k, 0.0).unwrap();
        }
        assert_eq!(s.transition_count(), 82);
        // 80 unread, 16 kept: the first 6 unread of the first half, then the latest 8.
        let mut taken = Vec::new();
        while let Some(t) = s.pop_new() {
            taken.push(t);
        }
        assert_eq!(taken.len(), 6 + 8);
        assert_eq!(s.dropped(), 80 - 14);
        assert_eq!(taken.last().map(|t| t.cause), Some(Cause::Reset));
        let kept: Vec<_> = s.transitions().collect();
        assert_eq!(kept.len(), KEPT);
        assert_eq!(kept[0].to, State::Enabling, "how it began");
        assert_eq!(kept[KEPT - 1].cause, Cause::Reset, "how it ended");
    }
}
