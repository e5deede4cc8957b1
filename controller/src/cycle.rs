//! One control cycle: feedback → SI positions → reference → law → command → drive.
//!
//! [`Controller`] owns the law, the trajectory, the encoder decoders and a backend, and
//! nothing else: no clock, no threads, no files. The runtime that calls
//! [`Controller::cycle`] owns time; it passes a [`Clock`] only so that compute and
//! exchange can be timed (a lockstep run passes [`NoClock`] and stays bit-for-bit
//! reproducible). Nothing here allocates.

use config::{AxisKind, Preset};
use hal::message::{FLAG_ENABLE, VERDICT_ACCEPTED, VERDICT_DEVICE_ERROR, WireDeviceError};
use hal::{
    CommandMode, DriveBackend, DriveCommand, DriveFeedback, EncoderDecoder, Faults, HalError,
    Identity, MAX_AXES, SessionRequest, Status,
};

use crate::envelope::Limit;
use crate::envelope::{Envelope, Reaction, StallMonitor, StopProfile, TdeWatch, Trip};
use crate::law::{LawOutput, Reference, TdcLaw};
use crate::plan::{Plan, Refused, Waypoint};
use crate::supervisor::{Cause, State, Supervisor, Transition};
use crate::trajectory::Trajectory;

/// A monotonic clock in ns, for timing only.
pub use hal::Clock;

/// No clock: every reading is zero.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoClock;

impl Clock for NoClock {
    fn now_ns(&self) -> u64 {
        0
    }
}

/// Timing of one cycle, ns. Filled by the runtime; zero in lockstep.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CycleTiming {
    /// Wake-up time minus the cycle's deadline (absolute clock).
    pub wake_latency_ns: i64,
    /// Reference and law.
    pub compute_ns: u64,
    /// Send the command and wait for the feedback.
    pub exchange_ns: u64,
    /// Wake-up to wake-up.
    pub period_ns: u64,
}

/// Everything recorded about one cycle. `Copy`, fixed size.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CycleRecord {
    /// Sequence number of the command this cycle sent: 1, 2, 3… with no gap, so that a
    /// reader can prove a recording has every cycle exactly once.
    pub seq: u64,
    /// Period index on the trajectory's clock (t = cycle·L); jumps when a real-time run
    /// skips periods after an overrun.
    pub cycle: u64,
    pub t_s: f64,
    pub reference: [f64; MAX_AXES],
    /// The reference's velocity θ̇d(k) and acceleration θ̈d(k), for a replay of the law.
    pub reference_vel: [f64; MAX_AXES],
    pub reference_acc: [f64; MAX_AXES],
    pub position: [f64; MAX_AXES],
    pub error: [f64; MAX_AXES],
    pub command: [f64; MAX_AXES],
    pub eps_hat: [f64; MAX_AXES],
    /// The law's velocity estimate θ̇(k) and time-delay estimate (eq. 8).
    pub velocity: [f64; MAX_AXES],
    pub tde: [f64; MAX_AXES],
    pub timing: CycleTiming,
    /// The supervisor's state at the end of the cycle.
    pub state: State,
    /// The drive's fault and status bits in the cycle's answer (`hal::Faults`,
    /// `hal::Status`; zero when none came).
    pub faults: u32,
    pub status: u32,
    /// The drive's raw encoder counts in the cycle's answer (θ(k+1)), per axis.
    pub counts: [u32; MAX_AXES],
}

/// Why a run stopped early. `Copy`: made on the real-time path.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum RunError {
    #[error("cycle {cycle}: drive exchange failed: {error}")]
    Hal { cycle: u64, error: HalError },
    #[error("cycle {cycle}: drive fault: {faults}{}", device_detail(error))]
    DriveFault {
        cycle: u64,
        faults: Faults,
        error: WireDeviceError,
    },
    /// The envelope tripped and the command was not sent.
    #[error("cycle {}: envelope: {trip}: {}, drive disabled", trip.cycle, reaction.name())]
    Trip { trip: Trip, reaction: Reaction },
    /// A controlled stop has brought every axis to rest: the run ends.
    #[error("cycle {}: envelope: {trip}: controlled stop, at rest, drive disabled", trip.cycle)]
    Stopped {
        trip: Trip,
        /// Always [`Reaction::ControlledStop`].
        reaction: Reaction,
    },
    /// The drive answered the enabling command without reporting itself enabled.
    #[error("cycle {cycle}: the drive did not enable on the enabling command")]
    NotEnabled { cycle: u64 },
    /// A cycle was asked for while the supervisor does not command the drive (a latched
    /// fault, or after a clean stop): reset and enable first.
    #[error("cycle {cycle}: the supervisor is {}: not commanding", state.name())]
    NotCommanding { cycle: u64, state: State },
}

fn device_detail(error: &WireDeviceError) -> String {
    if error.is_none() {
        String::new()
    } else {
        format!(" ({error})")
    }
}

/// Why a controller could not begin a session with its drive. Start-up only.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StartError {
    #[error("handshake with the {peer} failed: {error}")]
    Hal { peer: String, error: HalError },
    /// The configurations differ: one clause per field, both values.
    #[error("{0}")]
    Mismatch(String),
    #[error("the {peer} refused the session without naming a difference (verdict {verdict})")]
    Refused { peer: String, verdict: u32 },
    #[error("the {peer} could not configure its device: {error}")]
    Device {
        peer: String,
        error: WireDeviceError,
    },
    #[error(
        "the {peer} reports faults at the handshake: {faults}{}",
        device_detail(error)
    )]
    Fault {
        peer: String,
        faults: Faults,
        error: WireDeviceError,
    },
}

/// Per-joint tracking figures, accumulated without allocation.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct JointStats {
    pub max_abs_error: f64,
    pub t_max_error_s: f64,
    /// Time from the last zero crossing of the reference velocity to the maximum error.
    pub max_error_after_zero_velocity_s: f64,
    pub sum_abs_error: f64,
    pub peak_command: f64,
    /// Total variation of the command over the counted cycles, Σ|u(k) − u(k−1)|: the
    /// chattering measure (divided by the counted time it is per second).
    pub command_variation: f64,
    last_command: Option<f64>,
    last_zero_velocity_s: f64,
    last_ref_vel: f64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TrackingStats {
    /// Cycles counted (from `evaluate_from_s` on).
    pub cycles: u64,
    /// Cycles run.
    pub cycles_run: u64,
    pub evaluate_from_s: f64,
    pub joint: [JointStats; MAX_AXES],
}

impl TrackingStats {
    fn add(&mut self, t: f64, ref_vel: &[f64; MAX_AXES], out: &LawOutput, axes: usize) {
        let counted = t >= self.evaluate_from_s;
        for i in 0..axes {
            let j = &mut self.joint[i];
            if self.cycles_run > 0 && (j.last_ref_vel > 0.0) != (ref_vel[i] > 0.0) {
                j.last_zero_velocity_s = t;
            }
            j.last_ref_vel = ref_vel[i];
            if !counted {
                continue;
            }
            let e = out.error[i].abs();
            if e > j.max_abs_error {
                j.max_abs_error = e;
                j.t_max_error_s = t;
                j.max_error_after_zero_velocity_s = t - j.last_zero_velocity_s;
            }
            j.sum_abs_error += e;
            j.peak_command = j.peak_command.max(out.command[i].abs());
            if let Some(last) = j.last_command {
                j.command_variation += (out.command[i] - last).abs();
            }
            j.last_command = Some(out.command[i]);
        }
        self.cycles_run += 1;
        if counted {
            self.cycles += 1;
        }
    }

    /// The chattering measure: the command's total variation per second of counted
    /// time, command unit per s.
    pub fn chattering_per_s(&self, i: usize, period_s: f64) -> f64 {
        if self.cycles < 2 {
            0.0
        } else {
            self.joint[i].command_variation / ((self.cycles - 1) as f64 * period_s)
        }
    }

    pub fn mean_abs_error(&self, i: usize) -> f64 {
        if self.cycles == 0 {
            0.0
        } else {
            self.joint[i].sum_abs_error / self.cycles as f64
        }
    }
}

/// The controller side of one run.
#[derive(Debug)]
pub struct Controller<B> {
    law: TdcLaw,
    trajectory: Trajectory,
    decoder: [EncoderDecoder; MAX_AXES],
    backend: B,
    axes: usize,
    mode: CommandMode,
    period_s: f64,
    period_ns: u64,
    seq: u64,
    cycle: u64,
    position: [f64; MAX_AXES],
    stats: TrackingStats,
    drive: Identity,
    /// Where the drive asked the deadlines to fall (the handshake's reply), ns modulo the
    /// period on `CLOCK_MONOTONIC`; `None`: anywhere.
    grid_phase_ns: Option<u64>,
    /// The record of a cycle whose command was sent but whose answer failed.
    failed: Option<CycleRecord>,
    envelope: Envelope,
    /// A controlled stop under way.
    stop: Option<StopProfile>,
    /// The trip that began it.
    trip: Option<Trip>,
    /// The reference the law tracked last (a controlled stop starts from it).
    last_reference: Reference,
    /// Its time (a skip after an overrun puts it more than a period back).
    last_reference_t: f64,
    /// The command sent last.
    last_command: [f64; MAX_AXES],
    /// The positions measured before the latest, and the periods between the two.
    previous: Option<([f64; MAX_AXES], u64)>,
    /// The period index the latest positions were measured at.
    measured_at: u64,
    supervisor: Supervisor,
    stall: StallMonitor,
    /// The watch on the time-delay estimate (divergence, limit cycle).
    tde_watch: TdeWatch,
    /// A waypoint trajectory in place of the built-in one, and the period it began at.
    plan: Option<(Box<Plan>, u64)>,
    goal: Goal,
    goal_time_s: f64,
    /// Serving (`controller --serve`): goals come and go, an aborted one holds.
    serving: bool,
    /// A setpoint stream in place of the plan (serving).
    stream: Option<Stream>,
    setpoint_timeout_s: f64,
    /// The stamp of the command sent last.
    last_stamp: Option<u64>,
    /// Periods the drive answered `ENABLING` (its enable under way): the built-in
    /// trajectory begins after them, and the run is that much longer.
    enable_waited: u64,
    /// The period the built-in trajectory's time zero falls on.
    origin: u64,
    /// The agreed `drive.enable_timeout_ms`, in periods.
    enable_limit: u64,
}

/// A setpoint stream: the newest setpoint and the period it came for.
#[derive(Debug, Clone, Copy)]
struct Stream {
    last: Reference,
    at: u64,
}

impl Stream {
    /// The reference at `cycle`: the setpoint itself at its own period, then held at
    /// its velocity (no acceleration) until the next comes.
    fn at(&self, cycle: u64, period_s: f64) -> Reference {
        let n = cycle.saturating_sub(self.at);
        if n == 0 {
            return self.last;
        }
        let dt = n as f64 * period_s;
        let mut r = self.last;
        for i in 0..MAX_AXES {
            r.pos[i] += r.vel[i] * dt;
            r.acc[i] = 0.0;
        }
        r
    }
}

/// Where a waypoint trajectory stands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Goal {
    /// No waypoint trajectory.
    None,
    /// Running (or settling into its goal tolerance after the last waypoint).
    Running,
    /// Every joint within its goal tolerance, at this period.
    Succeeded { cycle: u64 },
    /// Path or goal tolerance broken (the trip says which): a controlled stop.
    Aborted(Trip),
    /// Stopped by a client's halt (serving).
    Halted { cycle: u64 },
}

/// Why a serving controller does not take a goal now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NotNow {
    NotServing,
    Stopping,
    NotCommanding(State),
    /// Built from a reference too old (the command thread fell behind).
    Stale,
    /// Reset or enable while a session runs.
    Commanding,
    /// Reset of a controller that is not faulted.
    NotFaulted(State),
    /// Enable of a controller that is not disabled (a latched fault: reset first).
    NotDisabled(State),
    /// The emergency stop latched for the process: only a restart clears it.
    EmergencyStop,
    /// The recording failed: nothing may run unrecorded that was meant to be.
    RecordingFailed,
}

impl core::fmt::Display for NotNow {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::NotServing => f.write_str("the controller is not serving (controller --serve)"),
            Self::Stopping => f.write_str("a controlled stop is under way: wait for it to end"),
            Self::NotCommanding(s) => write!(f, "the supervisor is {}: not commanding", s.name()),
            Self::Stale => f.write_str(
                "the plan was built from a reference too old (the controller's command \
                 thread fell behind): send it again",
            ),
            Self::Commanding => f.write_str(
                "the controller is enabled: reset and enable act after a fault has ended the \
                 session",
            ),
            Self::NotFaulted(s) => write!(f, "the supervisor is {}: nothing to reset", s.name()),
            Self::NotDisabled(s) => write!(
                f,
                "the supervisor is {}: enable needs it disabled{}",
                s.name(),
                if *s == State::Faulted {
                    " (reset the latched fault first)"
                } else {
                    ""
                }
            ),
            Self::RecordingFailed => f.write_str(
                "the recording failed (disk full, an I/O error): restart the controller with a \
                 recording it can write",
            ),
            Self::EmergencyStop => f.write_str(
                "the emergency stop has latched: restart the controller (and the drive) to \
                 clear it",
            ),
        }
    }
}

/// The identity this controller sends at the handshake.
pub fn identity() -> Identity {
    Identity::new("tdc controller", env!("CARGO_PKG_VERSION"))
}

impl<B: DriveBackend> Controller<B> {
    /// Begins a session with the drive behind `backend`: sends the preset's drive
    /// configuration, refuses any difference the drive reports (naming each field and
    /// both values), and takes the drive's unmoved first positions. Only a connected
    /// controller has a [`cycle`](Self::cycle).
    pub fn connect(preset: &Preset, mut backend: B) -> Result<Self, StartError> {
        let config = preset.drive_config();
        let request = SessionRequest {
            session: session_id(),
            config,
            controller: identity(),
        };
        let peer = backend.peer().to_owned();
        let reply = backend
            .open_session(&request)
            .map_err(|error| StartError::Hal {
                peer: peer.clone(),
                error,
            })?;
        // Compared here too: a drive that accepts anything is still caught.
        let diffs = hal::handshake::differences(&config, &reply.config);
        if !diffs.is_empty() {
            return Err(StartError::Mismatch(hal::handshake::describe(
                &peer,
                "this controller",
                &diffs,
            )));
        }
        match reply.verdict {
            VERDICT_ACCEPTED => {}
            VERDICT_DEVICE_ERROR => {
                return Err(StartError::Device {
                    peer,
                    error: reply.feedback.error,
                });
            }
            _ => {
                return Err(StartError::Refused {
                    peer,
                    verdict: reply.verdict,
                });
            }
        }
        let faults = reply.feedback.faults().stopping();
        if !faults.is_empty() {
            return Err(StartError::Fault {
                peer,
                faults,
                error: reply.feedback.error,
            });
        }
        let mut ctl = Self::new(preset, backend, reply.drive);
        ctl.grid_phase_ns =
            (reply.grid_phase_ns != hal::NO_GRID_PHASE).then_some(reply.grid_phase_ns);
        for i in 0..ctl.axes {
            ctl.position[i] = ctl.decoder[i].decode(reply.feedback.counts[i]);
        }
        ctl.law.reset(&[0.0; MAX_AXES]);
        Ok(ctl)
    }

    /// The drive's identity, from the handshake.
    pub fn drive(&self) -> &Identity {
        &self.drive
    }

    /// Where the drive asked the real-time deadlines to fall, ns on `CLOCK_MONOTONIC`
    /// modulo the period (the handshake's reply); `None`: anywhere.
    pub fn grid_phase_ns(&self) -> Option<u64> {
        self.grid_phase_ns
    }

    fn new(preset: &Preset, backend: B, drive: Identity) -> Self {
        let axes = preset.axes();
        let mut limit = [0.0; MAX_AXES];
        let mut resolution = [0.0; MAX_AXES];
        let mut decoder = [EncoderDecoder::new(hal::EncoderSpec::linear(1.0)); MAX_AXES];
        for i in 0..axes {
            limit[i] = preset.drive.axis[i].command_limit;
            resolution[i] = preset.drive.axis[i].encoder.resolution();
            decoder[i] = EncoderDecoder::new(preset.drive.axis[i].encoder);
        }
        Self {
            law: TdcLaw::new(&preset.controller, axes, limit),
            trajectory: Trajectory::new(preset.trajectory, axes),
            decoder,
            backend,
            axes,
            mode: preset.drive.mode,
            period_s: preset.controller.period_s,
            period_ns: (preset.controller.period_s * 1e9).round() as u64,
            seq: 0,
            cycle: 0,
            position: [0.0; MAX_AXES],
            stats: TrackingStats {
                evaluate_from_s: preset.controller.evaluate_from_s,
                ..TrackingStats::default()
            },
            drive,
            grid_phase_ns: None,
            failed: None,
            envelope: Envelope::new(preset.controller.envelope, axes, preset.controller.period_s),
            stop: None,
            trip: None,
            last_reference: Trajectory::new(preset.trajectory, axes).at(0.0),
            last_reference_t: -preset.controller.period_s,
            last_command: [0.0; MAX_AXES],
            last_stamp: None,
            previous: None,
            measured_at: 0,
            supervisor: Supervisor::new(),
            stall: StallMonitor::new(limit, resolution, axes, preset.controller.period_s),
            tde_watch: TdeWatch::new(
                &preset.controller.tde_watch,
                limit,
                axes,
                preset.controller.period_s,
            ),
            plan: None,
            goal: Goal::None,
            goal_time_s: preset.controller.goal_time_s,
            serving: false,
            stream: None,
            setpoint_timeout_s: preset.controller.setpoint_timeout_s,
            enable_waited: 0,
            origin: 0,
            enable_limit: (f64::from(preset.drive.enable_timeout_ms) * 1e-3
                / preset.controller.period_s)
                .ceil() as u64,
        }
    }

    /// Periods the drive answered that its enable was under way.
    pub fn enable_waited(&self) -> u64 {
        self.enable_waited
    }

    /// Whether the drive's enable is under way: it answered `ENABLING` to the last
    /// command and has not yet reported enabled.
    pub fn enable_pending(&self) -> bool {
        self.supervisor.state() == State::Enabling && self.enable_waited > 0
    }

    /// Parameters set online (the law, its gains, the envelope, the goal time) from
    /// this cycle on: the law keeps its state ([`TdcLaw::retune`]); a waypoint
    /// trajectory running is checked against the new envelope from now on.
    /// Allocation-free.
    pub fn retune(&mut self, params: &config::ControllerParams) {
        self.law.retune(params);
        self.tde_watch.retune(&params.tde_watch);
        self.envelope = Envelope::new(params.envelope, self.axes, self.period_s);
        self.goal_time_s = params.goal_time_s;
        self.setpoint_timeout_s = params.setpoint_timeout_s;
    }

    /// The record of the last cycle that failed after its command was sent (its
    /// feedback missing, malformed or faulted): a recording keeps it, so that the
    /// command that went out is never lost.
    pub fn failed_record(&self) -> Option<&CycleRecord> {
        self.failed.as_ref()
    }

    pub fn backend(&self) -> &B {
        &self.backend
    }

    pub fn backend_mut(&mut self) -> &mut B {
        &mut self.backend
    }

    pub fn stats(&self) -> &TrackingStats {
        &self.stats
    }

    pub fn cycles(&self) -> u64 {
        self.cycle
    }

    /// Latest measured positions θ(k), SI.
    pub fn position(&self) -> &[f64; MAX_AXES] {
        &self.position
    }

    /// The answer to the command of period `self.cycle`: θ(k+1), the drive's faults
    /// and, while enabling, whether it enabled. `Ok(true)`: the drive's enable is still
    /// under way (the command was not applied).
    fn take_feedback(&mut self, fb: &DriveFeedback, t: f64) -> Result<bool, RunError> {
        let at = self.cycle + 1;
        self.previous = Some((self.position, at.saturating_sub(self.measured_at)));
        self.measured_at = at;
        for i in 0..self.axes {
            self.position[i] = self.decoder[i].decode(fb.counts[i]);
        }
        let faults = fb.faults().stopping();
        if !faults.is_empty() {
            self.supervisor.fault(
                Cause::DriveFault {
                    faults,
                    error: fb.error,
                },
                self.cycle,
                t,
            );
            return Err(RunError::DriveFault {
                cycle: self.cycle,
                faults,
                error: fb.error,
            });
        }
        // Every command this controller sends enables the drive: every answer must say
        // it is enabled (the first one moves the supervisor on; a later one that does
        // not, without a fault of its own, is a drive that dropped out), or, before
        // the first, that its enable is under way, for the agreed time at most.
        let enabled = fb.status().contains(Status::ENABLED);
        if !enabled
            && fb.status().contains(Status::ENABLING)
            && self.supervisor.state() == State::Enabling
        {
            self.enable_waited += 1;
            if self.enable_waited > self.enable_limit + 1 {
                self.supervisor.fault(
                    Cause::EnableTimeout {
                        periods: self.enable_waited,
                    },
                    self.cycle,
                    t,
                );
                return Err(RunError::NotEnabled { cycle: self.cycle });
            }
            // Nothing was applied: the law starts again from rest at the next period,
            // and the trajectory (built-in or a plan) begins after the enable.
            self.law.reset(&[0.0; MAX_AXES]);
            self.tde_watch.reset();
            self.origin = self.cycle + 1;
            if let Some((_, start)) = self.plan.as_mut() {
                *start = self.origin;
            }
            return Ok(true);
        }
        self.supervisor.answered(enabled, self.cycle, t);
        if !enabled {
            self.supervisor.fault(Cause::NotEnabled, self.cycle, t);
        }
        if self.supervisor.state() == State::Faulted {
            return Err(RunError::NotEnabled { cycle: self.cycle });
        }
        Ok(false)
    }

    /// Follows `waypoints` (times from now) instead of the built-in trajectory, from the
    /// reference state the law tracked last (or, before the first cycle, the measured
    /// position at rest): continuous in position, velocity and acceleration. Refused,
    /// with nothing changed, if the waypoints are malformed or the plan leaves the
    /// motion envelope anywhere. Builds the plan (allocates): off the loop.
    pub fn follow(&mut self, waypoints: &[Waypoint], names: &[&str]) -> Result<f64, Refused> {
        let start = if self.seq == 0 {
            let mut r = Reference::default();
            r.pos[..self.axes].copy_from_slice(&self.position[..self.axes]);
            r
        } else {
            self.last_reference
        };
        let plan = Plan::new(&start, waypoints, self.axes)?;
        let mut env = [config::AxisEnvelope::OPEN; MAX_AXES];
        for (i, e) in env.iter_mut().enumerate().take(self.axes) {
            *e = *self.envelope.axis(i);
        }
        plan.check(&env, self.period_s, names)?;
        let duration = plan.duration_s();
        self.plan = Some((Box::new(plan), self.cycle));
        self.goal = Goal::Running;
        Ok(duration)
    }

    /// Whether it serves goals (`controller --serve`).
    pub fn serving(&self) -> bool {
        self.serving
    }

    /// The reference the law tracked last.
    pub fn last_reference(&self) -> Reference {
        self.last_reference
    }

    /// Where the waypoint trajectory stands.
    pub fn goal(&self) -> Goal {
        self.goal
    }

    /// Serving: holds the drive's first positions (at rest) and takes goals
    /// ([`install`](Self::install), [`halt`](Self::halt)) until stopped. Before the
    /// first cycle.
    pub fn serve(&mut self) {
        let mut r = Reference::default();
        r.pos[..self.axes].copy_from_slice(&self.position[..self.axes]);
        self.plan = Some((Box::new(Plan::hold(&r, self.axes)), self.cycle));
        self.serving = true;
    }

    /// The reference the current source (stop, plan, built-in trajectory) gives at
    /// period `cycle`.
    fn source_at(&self, cycle: u64) -> Reference {
        let t = cycle as f64 * self.period_s;
        match (&self.stop, &self.stream, &self.plan) {
            (Some(stop), _, _) => stop.at(t),
            (None, Some(stream), _) => stream.at(cycle, self.period_s),
            (None, None, Some((plan, start))) => {
                plan.at(cycle.saturating_sub(*start) as f64 * self.period_s)
            }
            _ => self
                .trajectory
                .at(cycle.saturating_sub(self.origin) as f64 * self.period_s),
        }
    }

    /// Serving: `plan` replaces what runs, beginning at the next cycle from the state
    /// the reference would have had there (continuous in position, velocity and
    /// acceleration). Returns the plan it replaced (to be dropped off the loop) and
    /// whether a goal was running (preempted). Refused while a controlled stop is under
    /// way or the supervisor does not command. Allocation-free.
    #[allow(clippy::type_complexity)]
    pub fn install(
        &mut self,
        mut plan: Box<Plan>,
    ) -> Result<(Option<Box<Plan>>, bool), (Box<Plan>, NotNow)> {
        if let Err(why) = self.taking_goals() {
            return Err((plan, why));
        }
        let next = self.source_at(self.cycle);
        plan.restart_from(&next);
        let preempted = self.goal == Goal::Running;
        let old = self.plan.replace((plan, self.cycle)).map(|(p, _)| p);
        self.stream = None;
        self.goal = Goal::Running;
        Ok((old, preempted))
    }

    /// Whether the reference the next cycle would follow is still `start`, exactly (in
    /// position, velocity and acceleration): a plan built and checked from it then
    /// holds however long ago that was (a hold does not move its reference).
    pub fn continues_from(&self, start: &Reference) -> bool {
        let next = self.source_at(self.cycle);
        let n = self.axes;
        next.pos[..n] == start.pos[..n]
            && next.vel[..n] == start.vel[..n]
            && next.acc[..n] == start.acc[..n]
    }

    /// Whether a goal may begin now: serving, enabled, no controlled stop under way.
    fn taking_goals(&self) -> Result<(), NotNow> {
        if !self.serving {
            return Err(NotNow::NotServing);
        }
        match self.supervisor.state() {
            State::Stopping => Err(NotNow::Stopping),
            State::Enabled => Ok(()),
            s => Err(NotNow::NotCommanding(s)),
        }
    }

    /// Serving: a setpoint stream replaces what runs, from the reference it would have
    /// had at the next cycle (held there until the first setpoint comes). Returns
    /// whether a goal was running (preempted). Refused as [`install`](Self::install) is.
    pub fn stream(&mut self) -> Result<bool, NotNow> {
        self.taking_goals()?;
        // Where the reference is, at its velocity, until the first setpoint comes.
        let mut last = self.source_at(self.cycle);
        last.acc = [0.0; MAX_AXES];
        let preempted = self.goal == Goal::Running;
        self.stream = Some(Stream {
            last,
            at: self.cycle,
        });
        self.goal = Goal::Running;
        Ok(preempted)
    }

    /// A new session of a serving controller goes on counting periods from `cycle`
    /// (the last session's end), so that its records, recordings and plans keep one
    /// time line. Before the first cycle.
    pub fn resume_at(&mut self, cycle: u64) {
        if self.seq == 0 {
            self.cycle = cycle;
            self.origin = cycle;
            self.measured_at = cycle;
            self.last_reference_t = cycle as f64 * self.period_s - self.period_s;
        }
    }

    /// Whether a setpoint stream runs (setpoints are taken).
    pub fn streaming(&self) -> bool {
        self.stream.is_some() && self.stop.is_none() && self.goal == Goal::Running
    }

    /// A streamed setpoint for this cycle (before it). Validated against the envelope:
    /// finite, inside the soft limits, the speed and acceleration bounds, and within
    /// `velocity_max` over the periods since the last setpoint of where the stream's
    /// reference is. A bad one aborts the stream: a controlled stop, then hold.
    /// Allocation-free.
    pub fn setpoint(&mut self, sp: &api::Setpoint) -> Result<(), Trip> {
        let Some(stream) = self.stream.filter(|_| self.streaming()) else {
            return Ok(());
        };
        let predicted = stream.at(self.cycle, self.period_s);
        let periods = self.cycle.saturating_sub(stream.at).max(1) as f64;
        let mut next = Reference::default();
        for i in 0..self.axes {
            let e = self.envelope.axis(i);
            let (p, v, a) = (sp.pos[i], sp.vel[i], sp.acc[i]);
            let jump = p - predicted.pos[i];
            let dv = v - predicted.vel[i];
            let span = self.period_s * periods;
            // Where it would come to rest, braking at the envelope's rate (as the
            // envelope checks every reference).
            let rest = p + v * v.abs() / (2.0 * e.acceleration_max);
            let bad = if !(p.is_finite() && v.is_finite() && a.is_finite()) {
                Some((f64::NAN, 0.0))
            } else if sp.axes as usize != self.axes {
                Some((f64::from(sp.axes), self.axes as f64))
            } else if p.min(rest) < e.position_min {
                Some((p.min(rest), e.position_min))
            } else if p.max(rest) > e.position_max {
                Some((p.max(rest), e.position_max))
            } else if v.abs() > e.velocity_max {
                Some((v, e.velocity_max))
            } else if a.abs() > e.acceleration_max {
                Some((a, e.acceleration_max))
            } else if jump.abs() > e.velocity_max * span {
                Some((jump, e.velocity_max * span))
            } else if dv.abs() > e.acceleration_max * span * (1.0 + 1e-9) {
                Some((dv, e.acceleration_max * span))
            } else {
                None
            };
            if let Some((value, bound)) = bad {
                let trip = Trip {
                    limit: Limit::Setpoint,
                    axis: i,
                    value,
                    bound,
                    cycle: self.cycle,
                };
                self.abort_goal(trip);
                return Err(trip);
            }
            next.pos[i] = p;
            next.vel[i] = v;
            next.acc[i] = a;
        }
        self.stream = Some(Stream {
            last: next,
            at: self.cycle,
        });
        Ok(())
    }

    /// Serving: the running goal ends aborted by `trip`; a controlled stop from the
    /// reference tracked last, then hold.
    fn abort_goal(&mut self, trip: Trip) {
        self.goal = Goal::Aborted(trip);
        let stop = StopProfile::new(&self.last_reference, self.last_reference_t, &self.envelope);
        self.stop = Some(stop);
        self.supervisor
            .stopping(Cause::GoalAborted(trip), self.cycle, self.now_s());
    }

    /// Serving: a controlled stop of the motion, then hold. Returns whether a goal was
    /// running (it ends `Halted`).
    pub fn halt(&mut self) -> Result<bool, NotNow> {
        self.taking_goals()?;
        let running = self.goal == Goal::Running;
        if running {
            self.goal = Goal::Halted { cycle: self.cycle };
        }
        let stop = StopProfile::new(&self.last_reference, self.last_reference_t, &self.envelope);
        self.stop = Some(stop);
        self.supervisor
            .stopping(Cause::Halt, self.cycle, self.now_s());
        Ok(running)
    }

    /// A waypoint trajectory's tolerances, before the law: the path tolerance while it
    /// runs, the goal tolerance after its last waypoint (succeeded once every joint is
    /// inside; aborted if `goal_time_s` passes first). `plan`: (duration, time into it).
    fn check_goal(&mut self, reference: &Reference, plan: Option<(f64, f64)>) -> Result<(), Trip> {
        if self.goal != Goal::Running || self.stop.is_some() {
            return Ok(());
        }
        // A stream: the path tolerance while it runs, and its deadline.
        let (duration, tp) = match (self.stream, plan) {
            (Some(stream), _) => {
                let gap = self.cycle.saturating_sub(stream.at) as f64 * self.period_s;
                if gap > self.setpoint_timeout_s {
                    return Err(Trip {
                        limit: Limit::SetpointTimeout,
                        axis: 0,
                        value: gap,
                        bound: self.setpoint_timeout_s,
                        cycle: self.cycle,
                    });
                }
                (f64::INFINITY, 0.0)
            }
            (None, Some(p)) => p,
            (None, None) => return Ok(()),
        };
        let mut inside = true;
        for i in 0..self.axes {
            let e = reference.pos[i] - self.position[i];
            let env = self.envelope.axis(i);
            if tp <= duration && e.abs() > env.path_tolerance {
                return Err(Trip {
                    limit: Limit::PathTolerance,
                    axis: i,
                    value: e,
                    bound: env.path_tolerance,
                    cycle: self.cycle,
                });
            }
            inside &= e.abs() <= env.goal_tolerance;
        }
        if tp >= duration {
            if inside {
                self.goal = Goal::Succeeded { cycle: self.cycle };
            } else if tp > duration + self.goal_time_s {
                let (axis, e) = (0..self.axes)
                    .map(|i| (i, reference.pos[i] - self.position[i]))
                    .find(|(i, e)| e.abs() > self.envelope.axis(*i).goal_tolerance)
                    .unwrap_or((0, 0.0));
                return Err(Trip {
                    limit: Limit::GoalTolerance,
                    axis,
                    value: e,
                    bound: self.envelope.axis(axis).goal_tolerance,
                    cycle: self.cycle,
                });
            }
        }
        Ok(())
    }

    /// The supervisor (state, latched fault, transitions).
    pub fn supervisor(&self) -> &Supervisor {
        &self.supervisor
    }

    /// The next transition not yet handed to the recorder.
    pub fn pop_transition(&mut self) -> Option<Transition> {
        self.supervisor.pop_new()
    }

    /// The time of the current period, s.
    pub fn now_s(&self) -> f64 {
        self.cycle as f64 * self.period_s
    }

    /// A stop was asked for (Ctrl-C, SIGTERM, the end of a service's motion): a
    /// controlled stop from the last reference, then the drive disabled and the
    /// supervisor `Disabled`. Nothing happens if no motion is under way.
    pub fn request_stop(&mut self) {
        if self.enable_pending() {
            // The drive's enable is under way and nothing has moved: there is no motion
            // to stop. Disabled at once (the caller sends the disabling command).
            self.supervisor
                .disabled(Cause::StopBeforeMotion, self.cycle, self.now_s());
            return;
        }
        if matches!(self.supervisor.state(), State::Enabling | State::Enabled) {
            let stop =
                StopProfile::new(&self.last_reference, self.last_reference_t, &self.envelope);
            self.stop = Some(stop);
            self.supervisor
                .stopping(Cause::StopRequest, self.cycle, self.now_s());
        }
    }

    /// The run ends for a reason the loop found (completion, the e-stop, an overrun, the
    /// recording): the supervisor's last transition. The caller sends the disabling
    /// command ([`stop`](Self::stop)).
    pub fn conclude(&mut self, cause: Cause) {
        let t = self.now_s();
        match cause {
            Cause::Completed => self.supervisor.disabled(cause, self.cycle, t),
            _ => self.supervisor.fault(cause, self.cycle, t),
        }
    }

    /// Clears a latched fault (the drive is disabled: its safe output holds). Motion
    /// needs a new session with the drive, whose faults latch until then.
    pub fn reset(&mut self) -> Result<(), crate::supervisor::Refused> {
        let t = self.now_s();
        self.supervisor.reset(self.cycle, t)
    }

    /// One full cycle: the law at t = k·L on θ(k), then the exchange that applies the
    /// command for the next period and returns θ(k+1).
    ///
    /// The motion envelope is checked on the reference and the measured position before
    /// the law, and on the command after it, before anything is sent ([`crate::envelope`]):
    /// a trip that leaves the feedback trustworthy begins a controlled stop (this cycle
    /// already tracks the stop reference), one that does not ends the cycle with
    /// [`RunError::Trip`] and nothing sent. A finished controlled stop ends the run with
    /// [`RunError::Stopped`] after its last exchange.
    pub fn cycle<C: Clock>(&mut self, clock: &C) -> Result<CycleRecord, RunError> {
        let t0 = clock.now_ns();
        let t = self.cycle as f64 * self.period_s;
        match self.supervisor.state() {
            // The first cycle of a session enables the drive; nothing else does.
            State::Disabled if self.seq == 0 => {
                let _ = self.supervisor.enable(self.cycle, t);
            }
            State::Enabling | State::Enabled | State::Stopping => {}
            state => {
                return Err(RunError::NotCommanding {
                    cycle: self.cycle,
                    state,
                });
            }
        }
        // (the plan's duration, the time into it)
        let plan_t = self
            .plan
            .as_ref()
            .map(|(p, start)| (p.duration_s(), (self.cycle - start) as f64 * self.period_s));
        let mut reference = self.source_at(self.cycle);
        let previous = self.previous.as_ref().map(|(p, n)| (p, *n));
        let checked = self
            .envelope
            .check_inputs(
                &reference,
                &self.position,
                previous,
                self.stop.is_some(),
                self.cycle,
            )
            .and_then(|()| self.check_goal(&reference, plan_t));
        if let Err(trip) = checked {
            // A stream's reference is the client's: where it (or its hold between
            // setpoints) breaks the reference's bounds, the stream is aborted, not the
            // session faulted. The controlled stop starts from the last reference, which
            // was inside them.
            let streamed = self.stream.is_some()
                && matches!(
                    trip.limit,
                    Limit::ReferencePositionMin
                        | Limit::ReferencePositionMax
                        | Limit::Velocity
                        | Limit::Acceleration
                );
            let goal_trip = streamed
                || matches!(
                    trip.limit,
                    Limit::PathTolerance
                        | Limit::GoalTolerance
                        | Limit::SetpointTimeout
                        | Limit::Setpoint
                );
            if goal_trip {
                self.goal = Goal::Aborted(trip);
            }
            // At the enabling cycle nothing has moved yet: a start far from the
            // reference (an axis left elsewhere, a trajectory for another home) has no
            // motion to stop, and a stop profile from the reference would drive the axis
            // toward it at once. The drive is never enabled.
            let reaction = match trip.limit.reaction() {
                Reaction::ControlledStop if self.supervisor.state() == State::Enabling => {
                    Reaction::SafeOutput
                }
                r => r,
            };
            match reaction {
                Reaction::ControlledStop => {
                    // From the state the law tracked last, one period ago: the stop
                    // reference continues it (position and velocity continuous).
                    let stop = StopProfile::new(
                        &self.last_reference,
                        self.last_reference_t,
                        &self.envelope,
                    );
                    reference = stop.at(t);
                    self.stop = Some(stop);
                    if goal_trip && self.serving {
                        // A goal's tolerance: the goal ends, the service holds.
                        self.supervisor
                            .stopping(Cause::GoalAborted(trip), self.cycle, t);
                    } else {
                        self.trip = Some(trip);
                        self.supervisor
                            .stopping(Cause::Trip(trip, reaction), self.cycle, t);
                    }
                }
                Reaction::SafeOutput => {
                    self.trip = Some(trip);
                    self.supervisor
                        .fault(Cause::Trip(trip, reaction), self.cycle, t);
                    return Err(RunError::Trip {
                        trip,
                        reaction: Reaction::SafeOutput,
                    });
                }
            }
        }
        let out = self.law.step(&reference, &self.position);
        if let Err(trip) = self
            .envelope
            .check_command(&out.command, &self.last_command, self.cycle)
            .and_then(|()| self.stall.check(&out.command, &self.position, self.cycle))
            .and_then(|()| self.tde_watch.check(&out.command, self.cycle))
        {
            self.trip = Some(trip);
            self.supervisor
                .fault(Cause::Trip(trip, Reaction::SafeOutput), self.cycle, t);
            return Err(RunError::Trip {
                trip,
                reaction: Reaction::SafeOutput,
            });
        }
        self.last_reference = reference;
        self.last_reference_t = t;
        self.last_command = out.command;
        self.seq += 1;
        let stamp = self.cycle * self.period_ns;
        self.last_stamp = Some(stamp);
        let mut cmd = DriveCommand::zeroed(self.seq, stamp, self.mode, self.axes);
        cmd.flags = FLAG_ENABLE;
        cmd.value = out.command;
        let t1 = clock.now_ns();
        let record = CycleRecord {
            seq: self.seq,
            cycle: self.cycle,
            t_s: t,
            reference: reference.pos,
            reference_vel: reference.vel,
            reference_acc: reference.acc,
            position: self.position,
            error: out.error,
            command: out.command,
            eps_hat: out.eps_hat,
            velocity: out.velocity,
            tde: out.tde,
            timing: CycleTiming {
                compute_ns: t1.saturating_sub(t0),
                ..CycleTiming::default()
            },
            state: self.supervisor.state(),
            faults: 0,
            status: 0,
            counts: [0; MAX_AXES],
        };
        // Trajectory time: the run's time after the drive's enable.
        let t_run = self.cycle.saturating_sub(self.origin) as f64 * self.period_s;
        let fb = match self.backend.exchange(&cmd) {
            Ok(fb) => fb,
            Err(error) => {
                if self.supervisor.state() != State::Enabling {
                    self.stats.add(t_run, &reference.vel, &out, self.axes);
                }
                self.supervisor.fault(Cause::Exchange(error), self.cycle, t);
                let mut record = record;
                record.timing.exchange_ns = clock.now_ns().saturating_sub(t1);
                record.state = self.supervisor.state();
                self.failed = Some(record);
                return Err(RunError::Hal {
                    cycle: self.cycle,
                    error,
                });
            }
        };
        let mut record = record;
        record.timing.exchange_ns = clock.now_ns().saturating_sub(t1);
        record.faults = fb.fault;
        record.status = fb.status;
        record.counts = fb.counts;
        // A fault names the cycle whose command it answers, as the record does.
        let enabling = self.supervisor.state() == State::Enabling;
        let answered = self.take_feedback(&fb, t);
        if !enabling || fb.status().contains(Status::ENABLED) {
            // An enable under way (or one that failed) applied nothing: not counted.
            self.stats.add(t_run, &reference.vel, &out, self.axes);
        }
        self.cycle += 1;
        if let Some(stop) = &self.stop
            && answered.is_ok()
            && stop.done(t)
        {
            let rest = stop.at(t).pos;
            self.supervisor.at_rest(self.cycle - 1, t);
            if self.supervisor.state() == State::Enabled {
                // Serving: hold where the stop came to rest.
                if let Some((plan, start)) = self.plan.as_mut() {
                    plan.become_hold(&rest);
                    *start = self.cycle;
                }
                self.stop = None;
                self.stream = None;
            }
        }
        record.state = self.supervisor.state();
        if let Err(e) = answered {
            self.failed = Some(record);
            return Err(e);
        }
        if let (State::Faulted, Some(trip)) = (self.supervisor.state(), self.trip) {
            // At rest and held after a trip: this cycle's record is kept, then the run
            // ends. (After a stop request the supervisor is `Disabled` and the record
            // goes out as usual; the loop sees the state and ends.)
            self.failed = Some(record);
            return Err(RunError::Stopped {
                trip,
                reaction: Reaction::ControlledStop,
            });
        }
        Ok(record)
    }

    /// The trip that began a controlled stop, if one did.
    pub fn trip(&self) -> Option<&Trip> {
        self.trip.as_ref()
    }

    /// Moves the trajectory time on by `n` periods without commanding (after an overrun
    /// in real time, so that the reference stays on the wall clock).
    pub fn skip_periods(&mut self, n: u64) {
        self.cycle += n;
        if self.enable_pending() {
            // The trajectory has not begun, and the law starts from rest (reset at the
            // last answer): nothing to resynchronise.
            self.origin = self.cycle;
            if let Some((_, start)) = self.plan.as_mut() {
                *start = self.origin;
            }
            return;
        }
        self.law.resync();
        // The command's change across the gap is not chattering: its time is not counted.
        for j in &mut self.stats.joint {
            j.last_command = None;
        }
    }

    /// Sends the disabling command: the drive goes to its safe output.
    pub fn stop(&mut self) -> Result<(), HalError> {
        self.seq += 1;
        // After the last stamp sent, even when its cycle failed before it counted.
        let stamp = match self.last_stamp {
            Some(last) => (self.cycle * self.period_ns).max(last + self.period_ns),
            None => self.cycle * self.period_ns,
        };
        self.last_stamp = Some(stamp);
        let cmd = DriveCommand::zeroed(self.seq, stamp, self.mode, self.axes);
        self.backend.exchange(&cmd).map(|_| ())
    }

    /// The period a next session goes on from ([`resume_at`](Self::resume_at)): the one
    /// after the last command sent (the disabling one, after [`stop`](Self::stop)),
    /// which is where the drive's time stands (it read for that period), so that the
    /// controller's period count and the drive's time stay one across sessions.
    pub fn next_session_cycle(&self) -> u64 {
        self.last_stamp
            .map_or(self.cycle, |s| (s / self.period_ns + 1).max(self.cycle))
    }
}

/// A session id unlikely to repeat: process id and the time of the handshake.
fn session_id() -> u64 {
    (u64::from(std::process::id()) << 40) ^ hal::clock::monotonic_ns()
}

/// Display unit and factor for a preset's axes.
pub fn display_unit(preset: &Preset) -> (&'static str, f64) {
    match preset.drive.axis[0].kind {
        AxisKind::Rotary => AxisKind::Rotary.display(),
        AxisKind::Linear => AxisKind::Linear.display(),
    }
}
