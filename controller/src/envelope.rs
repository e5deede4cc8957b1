//! The motion envelope, checked every cycle before the command leaves the controller,
//! and the controlled stop it falls back on.
//!
//! Two reactions, by what the trip says of the feedback:
//! - **controlled stop** (the feedback can be trusted: a soft position limit, the
//!   reference's speed or acceleration, the following error): the reference is replaced
//!   by a [`StopProfile`] that decelerates each axis from its last reference state to
//!   rest at `acceleration_max` (velocity continuous), the law keeps tracking it, and
//!   once every axis has been at rest for [`HOLD_S`] the drive is disabled;
//! - **immediate safe output** (it cannot: a non-finite position, reference or command,
//!   a command that jumps faster than `command_slew_per_s`): nothing more is sent but
//!   the disabling command.
//!
//! The soft position limits bound where the reference could still be brought to rest:
//! its position plus its braking distance v·|v| / (2·`acceleration_max`), so that a
//! controlled stop begun from any accepted reference ends inside them.
//!
//! During a controlled stop only the immediate checks apply (the trip that started it
//! would otherwise trip again), and the following error must stay below three times its
//! bound: a stop whose error keeps growing (a frozen encoder, a drive that does not
//! follow) escalates to the immediate safe output. Everything here is `Copy` and
//! allocation-free.

use config::AxisEnvelope;
use hal::MAX_AXES;

use crate::law::Reference;

/// During a controlled stop the following error may grow to this many times its bound
/// (a law's transient after the trip) before the stop escalates to the safe output.
pub const STOP_ERROR_FACTOR: f64 = 3.0;

/// How long the command may stay at its limit while the measured position does not
/// move (within two counts) before the axis counts as stalled, s.
pub const STALL_S: f64 = 0.05;

/// How long a controlled stop holds the axes at rest before the drive is disabled, s.
pub const HOLD_S: f64 = 0.1;

/// Which limit tripped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Limit {
    PositionMin,
    PositionMax,
    ReferencePositionMin,
    ReferencePositionMax,
    Velocity,
    Acceleration,
    FollowingError,
    /// The following error kept growing during a controlled stop, past three times its bound:
    /// the feedback (a frozen encoder) or the drive cannot be trusted to stop.
    FollowingErrorInStop,
    /// The measured position moved more in one period than `feedback_step_max`.
    FeedbackStep,
    /// The command has been at its limit for [`STALL_S`] while the measured position
    /// did not move: a frozen encoder, or a blocked axis.
    Stall,
    /// The time-delay estimate diverged or limit-cycles: the command sat at its limit,
    /// or swung across a quarter of its range against the last period's swing, in more
    /// than `tde_watch_fraction` of the last `tde_watch_window_s` (an M̄ outside the TDC
    /// stability bound, a feedback delay the estimate cannot take).
    TdeDivergence,
    /// A waypoint trajectory left its path tolerance: aborted.
    PathTolerance,
    /// A waypoint trajectory did not reach its goal tolerance within `goal_time_s`.
    GoalTolerance,
    /// A setpoint stream's next setpoint did not come within `setpoint_timeout_s`.
    SetpointTimeout,
    /// A streamed setpoint outside the envelope, not finite, or too far from the
    /// reference it continues (more than `velocity_max` over a period).
    Setpoint,
    CommandSlew,
    NonFinitePosition,
    NonFiniteReference,
    NonFiniteCommand,
}

impl Limit {
    /// The preset key of the limit (`following_error_max`), or what was not finite.
    pub const fn name(self) -> &'static str {
        match self {
            Self::PositionMin => "position_min (measured)",
            Self::PositionMax => "position_max (measured)",
            Self::ReferencePositionMin => "position_min (reference or its stop)",
            Self::ReferencePositionMax => "position_max (reference or its stop)",
            Self::Velocity => "velocity_max",
            Self::Acceleration => "acceleration_max",
            Self::FollowingError => "following_error_max",
            Self::FollowingErrorInStop => "3 × following_error_max (during a controlled stop)",
            Self::FeedbackStep => "feedback_step_max",
            Self::Stall => "the command at its limit with the position still (s)",
            Self::TdeDivergence => {
                "tde_divergence: the command at its limit or alternating across it, \
                 fraction of controller.tde_watch_window_s against tde_watch_fraction"
            }
            Self::PathTolerance => "path_tolerance",
            Self::GoalTolerance => "goal_tolerance (within goal_time_s)",
            Self::SetpointTimeout => "setpoint_timeout_s (s since the last setpoint)",
            Self::Setpoint => "a setpoint inside the envelope, continuing the reference",
            Self::CommandSlew => "command_slew_per_s",
            Self::NonFinitePosition => "a finite measured position",
            Self::NonFiniteReference => "a finite reference",
            Self::NonFiniteCommand => "a finite command",
        }
    }

    /// What a trip of this limit leads to.
    pub const fn reaction(self) -> Reaction {
        match self {
            Self::CommandSlew
            | Self::FollowingErrorInStop
            | Self::FeedbackStep
            | Self::Stall
            | Self::TdeDivergence
            | Self::NonFinitePosition
            | Self::NonFiniteReference
            | Self::NonFiniteCommand => Reaction::SafeOutput,
            _ => Reaction::ControlledStop,
        }
    }
}

/// The two reactions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reaction {
    /// Decelerate to rest within the limits while tracking, then disable.
    ControlledStop,
    /// Send nothing more but the disabling command.
    SafeOutput,
}

impl Reaction {
    pub const fn name(self) -> &'static str {
        match self {
            Self::ControlledStop => "controlled stop",
            Self::SafeOutput => "immediate safe output",
        }
    }
}

/// One trip: which limit, on which axis, the value and the bound, in which cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trip {
    pub limit: Limit,
    pub axis: usize,
    pub value: f64,
    pub bound: f64,
    pub cycle: u64,
}

impl core::fmt::Display for Trip {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "axis {} {}: {} against {}",
            self.axis,
            self.limit.name(),
            self.value,
            self.bound
        )
    }
}

/// The checks of one controller.
#[derive(Debug, Clone, Copy)]
pub struct Envelope {
    axis: [AxisEnvelope; MAX_AXES],
    axes: usize,
    period_s: f64,
}

impl Envelope {
    pub fn new(axis: [AxisEnvelope; MAX_AXES], axes: usize, period_s: f64) -> Self {
        Self {
            axis,
            axes,
            period_s,
        }
    }

    pub fn axis(&self, i: usize) -> &AxisEnvelope {
        &self.axis[i]
    }

    /// Before the law: the reference and what was measured. `previous`: the position
    /// measured `periods` periods before (none on the first cycle). `stopping`: only
    /// the immediate checks and the stop's following-error bound.
    pub fn check_inputs(
        &self,
        reference: &Reference,
        position: &[f64; MAX_AXES],
        previous: Option<(&[f64; MAX_AXES], u64)>,
        stopping: bool,
        cycle: u64,
    ) -> Result<(), Trip> {
        for i in 0..self.axes {
            let e = &self.axis[i];
            let trip = |limit, value, bound| {
                Err(Trip {
                    limit,
                    axis: i,
                    value,
                    bound,
                    cycle,
                })
            };
            let (p, v, a) = (reference.pos[i], reference.vel[i], reference.acc[i]);
            if !(p.is_finite() && v.is_finite() && a.is_finite()) {
                return trip(Limit::NonFiniteReference, p, 0.0);
            }
            let x = position[i];
            if !x.is_finite() {
                return trip(Limit::NonFinitePosition, x, 0.0);
            }
            if let Some((before, periods)) = previous {
                let step = x - before[i];
                let bound = e.feedback_step_max * periods.max(1) as f64;
                if step.abs() > bound {
                    return trip(Limit::FeedbackStep, step, bound);
                }
            }
            if stopping {
                if (p - x).abs() > STOP_ERROR_FACTOR * e.following_error_max {
                    return trip(
                        Limit::FollowingErrorInStop,
                        p - x,
                        STOP_ERROR_FACTOR * e.following_error_max,
                    );
                }
                continue;
            }
            // Where the reference would come to rest, braking at the envelope's rate.
            let rest = p + v * v.abs() / (2.0 * e.acceleration_max);
            if p.min(rest) < e.position_min {
                return trip(Limit::ReferencePositionMin, p.min(rest), e.position_min);
            }
            if p.max(rest) > e.position_max {
                return trip(Limit::ReferencePositionMax, p.max(rest), e.position_max);
            }
            if v.abs() > e.velocity_max {
                return trip(Limit::Velocity, v, e.velocity_max);
            }
            if a.abs() > e.acceleration_max {
                return trip(Limit::Acceleration, a, e.acceleration_max);
            }
            if x < e.position_min {
                return trip(Limit::PositionMin, x, e.position_min);
            }
            if x > e.position_max {
                return trip(Limit::PositionMax, x, e.position_max);
            }
            if (p - x).abs() > e.following_error_max {
                return trip(Limit::FollowingError, p - x, e.following_error_max);
            }
        }
        Ok(())
    }

    /// After the law, before the send: the command itself, against the last one sent.
    pub fn check_command(
        &self,
        command: &[f64; MAX_AXES],
        last: &[f64; MAX_AXES],
        cycle: u64,
    ) -> Result<(), Trip> {
        for i in 0..self.axes {
            let u = command[i];
            if !u.is_finite() {
                return Err(Trip {
                    limit: Limit::NonFiniteCommand,
                    axis: i,
                    value: u,
                    bound: 0.0,
                    cycle,
                });
            }
            let rate = (u - last[i]).abs() / self.period_s;
            if rate > self.axis[i].command_slew_per_s {
                return Err(Trip {
                    limit: Limit::CommandSlew,
                    axis: i,
                    value: rate,
                    bound: self.axis[i].command_slew_per_s,
                    cycle,
                });
            }
        }
        Ok(())
    }
}

/// Watches each axis for a stall: the command at its limit while the measured
/// position stays within two counts, for [`STALL_S`]. Nothing but a frozen encoder or
/// a blocked axis does that (a law with authority moves the axis), and a controlled
/// stop cannot be trusted to end it: the immediate safe output.
#[derive(Debug, Clone, Copy)]
pub struct StallMonitor {
    limit: [f64; MAX_AXES],
    still: [f64; MAX_AXES],
    /// Where each axis was when its stall began.
    anchor: [f64; MAX_AXES],
    count: [u32; MAX_AXES],
    cycles: u32,
    axes: usize,
}

impl StallMonitor {
    /// `limit`: the command limit per axis; `resolution`: one encoder count, SI.
    pub fn new(
        limit: [f64; MAX_AXES],
        resolution: [f64; MAX_AXES],
        axes: usize,
        period_s: f64,
    ) -> Self {
        let mut still = [0.0; MAX_AXES];
        for i in 0..axes {
            still[i] = 2.0 * resolution[i];
        }
        Self {
            limit,
            still,
            anchor: [0.0; MAX_AXES],
            count: [0; MAX_AXES],
            cycles: (STALL_S / period_s).round().max(1.0) as u32,
            axes,
        }
    }

    /// One cycle: the command about to be sent and the position it was computed on.
    pub fn check(
        &mut self,
        command: &[f64; MAX_AXES],
        position: &[f64; MAX_AXES],
        cycle: u64,
    ) -> Result<(), Trip> {
        for i in 0..self.axes {
            let saturated = command[i].abs() >= self.limit[i] * (1.0 - 1e-9);
            if !saturated || (position[i] - self.anchor[i]).abs() > self.still[i] {
                self.count[i] = 0;
                self.anchor[i] = position[i];
            }
            if saturated {
                self.count[i] += 1;
                if self.count[i] > self.cycles {
                    return Err(Trip {
                        limit: Limit::Stall,
                        axis: i,
                        value: f64::from(self.count[i]) * STALL_S / f64::from(self.cycles),
                        bound: STALL_S,
                        cycle,
                    });
                }
            }
        }
        Ok(())
    }
}

/// Watches each axis' time-delay estimate for a divergence or a limit cycle, O(1) per
/// cycle and allocation-free: a period is *bad* when the command is at its limit, or
/// when it swings the other way from the last period's swing, at least as far, and by
/// more than a quarter of its range (|u(k) − u(k−1)| ≥ max(limit/2, |u(k−1) − u(k−2)|)
/// with the sign of u(k−1) − u(k−2) reversed): an alternation that grows. An
/// estimate outside the TDC bound grows as (1 − M̄/M)^k, alternating at the period: its
/// swings pass a quarter of the range within tens of periods, then it bangs between
/// the limits, every period bad. A law that tracks chatters with the encoder's
/// quantization, swings of a few per cent of the range, and saturates briefly if at all.
/// More than `fraction` of the last `window` periods bad trips
/// [`Limit::TdeDivergence`]: the immediate safe output, since a controlled stop would
/// track its profile with the same estimate. The following error would come later, if
/// at all: a command banging between its limits averages out, the joint barely moves.
#[derive(Debug, Clone)]
pub struct TdeWatch {
    limit: [f64; MAX_AXES],
    /// The last two commands per axis, u(k−1) and u(k−2).
    last: [[f64; 2]; MAX_AXES],
    /// Commands seen since the start (saturates at 2): a swing needs two.
    seen: u8,
    /// One bit per period of the window per axis, a ring; `bad` counts its set bits.
    bits: [[u64; TDE_WORDS]; MAX_AXES],
    bad: [usize; MAX_AXES],
    head: usize,
    window: usize,
    trip_above: usize,
    axes: usize,
    period_s: f64,
}

const TDE_WORDS: usize = config::MAX_TDE_WATCH_WINDOW / 64;

impl TdeWatch {
    /// `limit`: the command limit per axis.
    pub fn new(
        watch: &config::TdeWatch,
        limit: [f64; MAX_AXES],
        axes: usize,
        period_s: f64,
    ) -> Self {
        let window = watch.window.clamp(1, config::MAX_TDE_WATCH_WINDOW);
        Self {
            limit,
            last: [[0.0; 2]; MAX_AXES],
            seen: 0,
            bits: [[0; TDE_WORDS]; MAX_AXES],
            bad: [0; MAX_AXES],
            head: 0,
            window,
            trip_above: (watch.fraction * window as f64).floor() as usize,
            axes,
            period_s,
        }
    }

    /// The window and fraction of a retune, the history kept where the window is the
    /// same (else begun afresh).
    pub fn retune(&mut self, watch: &config::TdeWatch) {
        let fresh = Self::new(watch, self.limit, self.axes, self.period_s);
        if fresh.window != self.window {
            *self = fresh;
        } else {
            self.trip_above = fresh.trip_above;
        }
    }

    /// Forgets the history (a new start from rest).
    pub fn reset(&mut self) {
        self.bits = [[0; TDE_WORDS]; MAX_AXES];
        self.bad = [0; MAX_AXES];
        self.seen = 0;
        self.head = 0;
    }

    /// One cycle: the command about to be sent.
    pub fn check(&mut self, command: &[f64; MAX_AXES], cycle: u64) -> Result<(), Trip> {
        let slot = self.head;
        let (word, bit) = (slot / 64, 1u64 << (slot % 64));
        let mut tripped = None;
        for i in 0..self.axes {
            let u = command[i];
            let lim = self.limit[i];
            let [u1, u2] = self.last[i];
            let at_limit = u.abs() >= lim * (1.0 - 1e-9);
            let swing = u - u1;
            let last_swing = u1 - u2;
            let alternating = self.seen >= 2
                && swing * last_swing < 0.0
                && swing.abs() >= last_swing.abs()
                && swing.abs() >= 0.5 * lim;
            let bad = at_limit || alternating;
            let bits = &mut self.bits[i][word];
            if *bits & bit != 0 {
                self.bad[i] -= 1;
            }
            if bad {
                *bits |= bit;
                self.bad[i] += 1;
            } else {
                *bits &= !bit;
            }
            self.last[i] = [u, u1];
            if self.bad[i] > self.trip_above && tripped.is_none() {
                tripped = Some(Trip {
                    limit: Limit::TdeDivergence,
                    axis: i,
                    value: self.bad[i] as f64 / self.window as f64,
                    bound: self.trip_above as f64 / self.window as f64,
                    cycle,
                });
            }
        }
        self.seen = self.seen.saturating_add(1).min(2);
        self.head = (self.head + 1) % self.window;
        tripped.map_or(Ok(()), Err)
    }
}

/// A controlled stop: from a reference state, each axis decelerates at its
/// `acceleration_max` to rest and stays there. Velocity is continuous; acceleration
/// steps to the deceleration.
#[derive(Debug, Clone, Copy)]
pub struct StopProfile {
    t0: f64,
    p0: [f64; MAX_AXES],
    v0: [f64; MAX_AXES],
    decel: [f64; MAX_AXES],
    axes: usize,
    /// When the last axis comes to rest, s after `t0`.
    duration_s: f64,
}

impl StopProfile {
    /// From `from` (the last reference the law tracked), beginning at time `t0`.
    pub fn new(from: &Reference, t0: f64, envelope: &Envelope) -> Self {
        let mut p0 = [0.0; MAX_AXES];
        let mut v0 = [0.0; MAX_AXES];
        let mut decel = [0.0; MAX_AXES];
        let mut duration_s: f64 = 0.0;
        for i in 0..envelope.axes {
            p0[i] = from.pos[i];
            v0[i] = from.vel[i];
            decel[i] = envelope.axis(i).acceleration_max;
            if v0[i] != 0.0 {
                duration_s = duration_s.max(v0[i].abs() / decel[i]);
            }
        }
        Self {
            t0,
            p0,
            v0,
            decel,
            axes: envelope.axes,
            duration_s,
        }
    }

    /// The stop reference at time `t`.
    pub fn at(&self, t: f64) -> Reference {
        let tau = (t - self.t0).max(0.0);
        let mut r = Reference::default();
        for i in 0..self.axes {
            let (p0, v0, d) = (self.p0[i], self.v0[i], self.decel[i]);
            let s = v0.signum();
            let t_stop = if v0 == 0.0 { 0.0 } else { v0.abs() / d };
            if tau < t_stop {
                r.pos[i] = p0 + v0 * tau - 0.5 * s * d * tau * tau;
                r.vel[i] = v0 - s * d * tau;
                r.acc[i] = -s * d;
            } else {
                r.pos[i] = p0 + 0.5 * v0 * t_stop;
            }
        }
        r
    }

    /// Whether every axis has been at rest for [`HOLD_S`] at time `t`.
    pub fn done(&self, t: f64) -> bool {
        t - self.t0 >= self.duration_s + HOLD_S
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn envelope() -> Envelope {
        let mut axis = [AxisEnvelope::OPEN; MAX_AXES];
        axis[0] = AxisEnvelope {
            position_min: -1.0,
            position_max: 1.0,
            velocity_max: 2.0,
            acceleration_max: 4.0,
            following_error_max: 0.1,
            command_slew_per_s: 1000.0,
            feedback_step_max: 0.01,
            path_tolerance: 0.05,
            goal_tolerance: 0.01,
        };
        Envelope::new(axis, 1, 0.001)
    }

    fn reference(p: f64, v: f64, a: f64) -> Reference {
        let mut r = Reference::default();
        r.pos[0] = p;
        r.vel[0] = v;
        r.acc[0] = a;
        r
    }

    #[test]
    fn each_limit_trips_with_its_reaction() {
        let e = envelope();
        let ok = reference(0.5, 1.0, 1.0);
        let at = |x: f64| {
            let mut p = [0.0; MAX_AXES];
            p[0] = x;
            p
        };
        assert_eq!(e.check_inputs(&ok, &at(0.45), None, false, 7), Ok(()));
        let cases = [
            (reference(1.2, 0.0, 0.0), 1.2, Limit::ReferencePositionMax),
            (reference(0.5, -2.5, 0.0), 0.5, Limit::Velocity),
            (reference(0.5, 0.0, 5.0), 0.5, Limit::Acceleration),
            (ok, 0.3, Limit::FollowingError),
            (reference(0.0, 0.0, 0.0), -1.05, Limit::PositionMin),
            (ok, f64::NAN, Limit::NonFinitePosition),
            (
                reference(f64::INFINITY, 0.0, 0.0),
                0.0,
                Limit::NonFiniteReference,
            ),
        ];
        for (r, x, limit) in cases {
            let trip = e
                .check_inputs(&r, &at(x), None, false, 7)
                .expect_err("trips");
            assert_eq!(trip.limit, limit);
            assert_eq!(trip.cycle, 7);
        }
        assert_eq!(Limit::FollowingError.reaction(), Reaction::ControlledStop);
        assert_eq!(Limit::NonFinitePosition.reaction(), Reaction::SafeOutput);
        // While stopping, only what is not finite, a jump, or three times the following
        // error trips, and all of those are the immediate safe output.
        assert_eq!(e.check_inputs(&ok, &at(0.25), None, true, 8), Ok(()));
        for x in [f64::NAN, 0.15] {
            let trip = e
                .check_inputs(&ok, &at(x), None, true, 8)
                .expect_err("trips");
            assert_eq!(trip.limit.reaction(), Reaction::SafeOutput);
        }
        assert_eq!(
            e.check_inputs(&ok, &at(0.15), None, true, 8)
                .expect_err("escalates")
                .limit,
            Limit::FollowingErrorInStop
        );
        // A jump of the measured position: against the bound times the periods between.
        let jump = e
            .check_inputs(&ok, &at(0.45), Some((&at(0.43), 1)), false, 9)
            .expect_err("jump");
        assert_eq!((jump.limit, jump.bound), (Limit::FeedbackStep, 0.01));
        assert_eq!(
            e.check_inputs(&ok, &at(0.45), Some((&at(0.43), 3)), false, 9),
            Ok(()),
            "three periods after an overrun skip"
        );
        // The braking distance counts: at 0.9 moving at 1.0 it would stop at
        // 0.9 + 1/(2·4) = 1.025, past 1.0.
        let braking = e
            .check_inputs(&reference(0.9, 1.0, 0.0), &at(0.9), None, false, 10)
            .expect_err("stop distance");
        assert_eq!(braking.limit, Limit::ReferencePositionMax);
        assert!((braking.value - 1.025).abs() < 1e-12);
        let mut u = [0.0; MAX_AXES];
        u[0] = 2.0; // 2000 per s against 1000
        let trip = e.check_command(&u, &[0.0; MAX_AXES], 9).expect_err("slew");
        assert_eq!(trip.limit, Limit::CommandSlew);
        assert_eq!(trip.limit.reaction(), Reaction::SafeOutput);
    }

    fn watch(window: usize, fraction: f64) -> TdeWatch {
        let mut limit = [0.0; MAX_AXES];
        limit[0] = 2.0;
        TdeWatch::new(&config::TdeWatch { window, fraction }, limit, 1, 0.001)
    }

    /// The first cycle `commands` trips `w` at, if any.
    fn first_trip(w: &mut TdeWatch, commands: impl Iterator<Item = f64>) -> Option<(u64, Trip)> {
        for (k, u) in commands.enumerate() {
            let mut c = [0.0; MAX_AXES];
            c[0] = u;
            if let Err(t) = w.check(&c, k as u64) {
                return Some((k as u64, t));
            }
        }
        None
    }

    #[test]
    fn a_growing_alternation_trips_the_tde_watch_and_chattering_does_not() {
        // (1 − M̄/M)^k with M̄ = 2.5·M: ×(−1.5) per period from 1e-3, clamped at ±2.
        let diverging = (0..400).map(|k| (1e-3 * (-1.5f64).powi(k)).clamp(-2.0, 2.0));
        let (k, trip) = first_trip(&mut watch(200, 0.5), diverging).expect("a trip");
        assert_eq!((trip.limit, trip.axis), (Limit::TdeDivergence, 0));
        // Bad from the swing past 1 (k ≈ 14), then every period: 101 of 200 at k ≈ 114.
        assert!((110..=120).contains(&k), "tripped at {k}");
        assert!(trip.value > 0.5 && trip.bound == 0.5, "{trip}");
        // Chattering of a tenth of the range around a held load, for ever: never.
        let chattering = (0..20_000).map(|k| 0.5 + if k % 2 == 0 { 0.2 } else { -0.2 });
        assert!(first_trip(&mut watch(200, 0.5), chattering).is_none());
        // Held at the limit: trips once more than half the window has been.
        let held = (0..1000).map(|k| if k < 300 { 0.0 } else { 2.0 });
        let (k, _) = first_trip(&mut watch(200, 0.5), held).expect("a trip");
        assert_eq!(k, 300 + 100);
        // A saturation shorter than the fraction of the window, again and again: never.
        let bursts = (0..20_000).map(|k| if k % 400 < 90 { -2.0 } else { 0.3 });
        assert!(first_trip(&mut watch(200, 0.5), bursts).is_none());
    }

    #[test]
    fn the_tde_watch_forgets_on_reset_and_keeps_its_count_through_a_retune() {
        let mut w = watch(100, 0.5);
        assert!(first_trip(&mut w, (0..40).map(|_| 2.0)).is_none());
        w.retune(&config::TdeWatch {
            window: 100,
            fraction: 0.3,
        });
        // 40 at the limit kept: the 31st of the window trips under the new fraction...
        let mut c = [0.0; MAX_AXES];
        c[0] = 2.0;
        assert!(w.check(&c, 40).is_err());
        // ... and after a reset the count begins again.
        w.reset();
        assert!(first_trip(&mut w, (0..30).map(|_| 2.0)).is_none());
    }

    #[test]
    fn a_saturated_command_on_a_still_axis_is_a_stall() {
        let mut limit = [0.0; MAX_AXES];
        limit[0] = 10.0;
        let mut res = [0.0; MAX_AXES];
        res[0] = 1e-3;
        let mut m = StallMonitor::new(limit, res, 1, 0.001);
        let (mut u, mut x) = ([0.0; MAX_AXES], [0.0; MAX_AXES]);
        u[0] = 10.0;
        // Saturated but moving: never a stall.
        for k in 0..200u32 {
            x[0] = f64::from(k) * 0.01;
            assert_eq!(m.check(&u, &x, k.into()), Ok(()));
        }
        // Saturated and still (within two counts): a stall after 50 cycles.
        let mut tripped = None;
        for k in 0..100u64 {
            x[0] = 5.0 + if k % 2 == 0 { 0.0 } else { 1.5e-3 };
            if let Err(t) = m.check(&u, &x, k) {
                tripped = Some((k, t));
                break;
            }
        }
        let (k, trip) = tripped.expect("a stall");
        assert_eq!((k, trip.limit), (50, Limit::Stall));
        assert_eq!(trip.limit.reaction(), Reaction::SafeOutput);
        // Still but not saturated: nothing.
        let mut m = StallMonitor::new(limit, res, 1, 0.001);
        u[0] = 9.0;
        for k in 0..200 {
            assert_eq!(m.check(&u, &x, k), Ok(()));
        }
    }

    #[test]
    fn a_controlled_stop_decelerates_to_rest_without_a_velocity_jump() {
        let e = envelope();
        let stop = StopProfile::new(&reference(0.2, 1.6, 3.0), 5.0, &e);
        let start = stop.at(5.0);
        assert_eq!(
            (start.pos[0], start.vel[0]),
            (0.2, 1.6),
            "continuous at the trip"
        );
        let mut last_v = 1.6;
        for k in 0..1000 {
            let r = stop.at(5.0 + f64::from(k) * 1e-3);
            assert!(r.vel[0] <= last_v + 1e-12, "never speeds up");
            assert!(r.vel[0] >= 0.0, "never reverses");
            assert!(r.acc[0].abs() <= 4.0);
            last_v = r.vel[0];
        }
        // At rest after v0/d = 0.4 s, 0.2 + 1.6·0.4/2 = 0.52 further on.
        let end = stop.at(5.5);
        assert_eq!(end.vel[0], 0.0);
        assert!((end.pos[0] - 0.52).abs() < 1e-12);
        assert!(!stop.done(5.45));
        assert!(stop.done(5.5 + 1e-9));
    }
}
