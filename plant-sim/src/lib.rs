//! # plant-sim: the hardware the controller is tested against
//!
//! Plant models of the paper's experiments with nonlinear friction, each presented to
//! the HAL as a [`hal::DriveDevice`] that takes drive commands (voltage or torque) and
//! answers with raw, quantized, optionally noisy encoder counts, exactly as drive I/O
//! would. The controller cannot tell it from hardware.
//!
//! - [`one_dof`]: the 1-DOF arm of section 3.2 and the JTM10 linear motor, eq. (25);
//! - [`arm`]: the spatial RRR arm standing in for the Faraman-AT2 of section 4.2;
//! - [`friction`]: Coulomb, stiction, Stribeck and viscous friction, integrated
//!   implicitly so that a stuck joint really sticks.
//!
//! Integration uses a fixed inner step (`plant.substep_s`) well below the control
//! period; the same seed gives a bit-identical trajectory.

pub mod arm;
pub mod friction;
pub mod one_dof;
pub mod realism;

use config::{
    ARM_JOINTS, AxisRealism, FaultKind, FaultSchedule, FrictionParams, PlantModel, Preset,
};
use hal::message::{DeviceErrorKind, Faults};
use hal::{Activation, DeviceError, DriveConfig, DriveDevice, EncoderSpec, MAX_AXES, Written};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;

use arm::{Arm, Transmission};
use one_dof::OneDof;
use realism::{CurrentLoop, Delay, Ripple};

/// Which dynamics a [`SimPlant`] integrates.
#[derive(Debug, Clone)]
enum Dynamics {
    OneDof(OneDof),
    /// Boxed (once, at start-up): the arm's state is ten times a single axis'.
    Arm(Box<Arm>),
}

/// A simulated drive with its plant behind it.
#[derive(Debug, Clone)]
pub struct SimPlant {
    dynamics: Dynamics,
    axes: usize,
    encoder: [EncoderSpec; MAX_AXES],
    limit: [f64; MAX_AXES],
    substep_s: f64,
    noise_counts: [f64; MAX_AXES],
    rng: Pcg64Mcg,
    time_s: f64,
    /// Drive time the world has been integrated to, ns.
    time_ns: u64,
    /// The output held since the last write.
    output: [f64; MAX_AXES],
    /// The preset's scheduled faults (the device's kinds act here; the transport's in
    /// the serve loop, [`TransportFaults`]).
    faults: FaultSchedule,
    /// Counts held by a frozen encoder, per axis, while its window lasts.
    frozen: [Option<u32>; MAX_AXES],
    /// Drive time of the last `configure` (a new session: the drive's fault reset). A
    /// transient device error (one with a duration) that began before it is over, as
    /// a real drive's fault reset clears a transient encoder error.
    reset_at_ns: u64,
    /// How long an enable takes (`plant.enable_delay_s`), ns.
    enable_delay_ns: u64,
    /// Drive time the enable under way began.
    enable_began_ns: Option<u64>,
    /// Per axis, how the simulated hardware departs from the ideal (all off by
    /// default; see [`realism`]).
    realism: [AxisRealism; MAX_AXES],
    /// Whether any axis has a current loop or ripple: then the torque is worked out
    /// per substep, else once per period as for the ideal plant.
    per_substep: bool,
    current_loop: [CurrentLoop; MAX_AXES],
    ripple: [Ripple; MAX_AXES],
    /// Commands waiting out their latency, and counts aged by the feedback's.
    command_delay: [Delay<f64>; MAX_AXES],
    feedback_delay: [Delay<u32>; MAX_AXES],
    /// Whether the feedback delay holds counts of this session yet.
    feedback_primed: bool,
}

/// Why a preset cannot be simulated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnsupportedModel;

/// Why a simulated drive cannot be served.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SimError {
    /// The preset's plant model cannot be simulated.
    Unsupported,
    /// The drive configuration (or watchdog) is refused.
    Config(hal::handshake::ConfigInvalid),
}

impl core::fmt::Display for SimError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Unsupported => f.write_str("the plant model cannot be simulated"),
            Self::Config(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for SimError {}

impl SimPlant {
    /// Builds the plant a validated preset describes, at its initial position, at rest.
    pub fn from_preset(preset: &Preset) -> Result<Self, UnsupportedModel> {
        let p = &preset.plant;
        let axes = preset.axes();
        let friction = realism::spread_friction(&p.friction, &p.realism, axes, p.seed);
        let dynamics = match p.model {
            PlantModel::RrrArm { .. } => {
                let mut position = [0.0; ARM_JOINTS];
                position.copy_from_slice(&p.initial_position[..ARM_JOINTS]);
                let r = &p.realism;
                let mut link = [FrictionParams::NONE; ARM_JOINTS];
                link.copy_from_slice(&friction[..ARM_JOINTS]);
                let mut arm = Arm::new(&p.model, link, position).ok_or(UnsupportedModel)?;
                if r[..ARM_JOINTS].iter().any(AxisRealism::two_mass) {
                    let mut t = Transmission {
                        stiffness: [0.0; ARM_JOINTS],
                        damping: [0.0; ARM_JOINTS],
                        half_backlash: [0.0; ARM_JOINTS],
                        motor_friction: [FrictionParams::NONE; ARM_JOINTS],
                    };
                    for i in 0..ARM_JOINTS {
                        t.stiffness[i] = r[i].stiffness;
                        t.damping[i] = r[i].damping;
                        t.half_backlash[i] = 0.5 * r[i].backlash;
                        let (motor, link) =
                            realism::split_friction(&friction[i], r[i].motor_friction_fraction);
                        t.motor_friction[i] = motor;
                        if let Some(f) = arm.friction_mut(i) {
                            *f = link;
                        }
                    }
                    arm = arm.with_transmission(t);
                }
                Dynamics::Arm(Box::new(arm))
            }
            _ => Dynamics::OneDof(
                OneDof::new(&p.model, friction[0], p.initial_position[0])
                    .ok_or(UnsupportedModel)?,
            ),
        };
        // The command that makes a force of one at the motor (cogging is a force).
        let per_newton = match &dynamics {
            Dynamics::OneDof(d) => 1.0 / d.input_gain(),
            Dynamics::Arm(_) => 1.0,
        };
        let mut current_loop = [CurrentLoop::OFF; MAX_AXES];
        let mut ripple = [Ripple::OFF; MAX_AXES];
        let mut command_delay = [Delay::new(0, 0.0); MAX_AXES];
        let mut feedback_delay = [Delay::new(0, 0); MAX_AXES];
        for i in 0..axes {
            let r = &p.realism[i];
            current_loop[i] = CurrentLoop::new(r.current_bandwidth_hz, p.substep_s);
            ripple[i] = Ripple::new(r, per_newton);
            command_delay[i] = Delay::new(r.command_latency, 0.0);
            feedback_delay[i] = Delay::new(r.feedback_latency, 0);
        }
        let per_substep = (0..axes).any(|i| current_loop[i].on() || ripple[i].on());
        let mut encoder = [EncoderSpec::linear(1.0); MAX_AXES];
        let mut limit = [0.0; MAX_AXES];
        for i in 0..axes {
            encoder[i] = preset.drive.axis[i].encoder;
            limit[i] = preset.drive.axis[i].command_limit;
        }
        Ok(Self {
            dynamics,
            axes,
            encoder,
            limit,
            substep_s: p.substep_s,
            noise_counts: p.noise_counts,
            rng: Pcg64Mcg::seed_from_u64(p.seed),
            time_s: 0.0,
            time_ns: 0,
            output: [0.0; MAX_AXES],
            faults: p.faults,
            frozen: [None; MAX_AXES],
            reset_at_ns: 0,
            enable_delay_ns: (p.enable_delay_s * 1e9).round() as u64,
            enable_began_ns: None,
            realism: p.realism,
            per_substep,
            current_loop,
            ripple,
            command_delay,
            feedback_delay,
            feedback_primed: false,
        })
    }

    /// The positions the encoders see (rad or m at the joint): the motor side of a
    /// compliant transmission, else the joint.
    pub fn encoder_position(&self, out: &mut [f64]) {
        match &self.dynamics {
            Dynamics::OneDof(d) => out[0] = d.position,
            Dynamics::Arm(a) => out[..ARM_JOINTS].copy_from_slice(a.encoder_position().as_slice()),
        }
    }

    /// The friction of one joint this run (after the preset's seeded spread), at the
    /// link side; `None` past the last axis.
    pub fn friction(&self, axis: usize) -> Option<FrictionParams> {
        match &self.dynamics {
            Dynamics::OneDof(d) if axis == 0 => Some(d.friction()),
            Dynamics::OneDof(_) => None,
            Dynamics::Arm(a) => a.friction(axis),
        }
    }

    /// True joint positions (rad or m), for tests and reports; not what the drive sends.
    pub fn position(&self, out: &mut [f64]) {
        match &self.dynamics {
            Dynamics::OneDof(d) => out[0] = d.position,
            Dynamics::Arm(a) => out[..ARM_JOINTS].copy_from_slice(a.position.as_slice()),
        }
    }

    /// True joint velocities.
    pub fn velocity(&self, out: &mut [f64]) {
        match &self.dynamics {
            Dynamics::OneDof(d) => out[0] = d.velocity,
            Dynamics::Arm(a) => out[..ARM_JOINTS].copy_from_slice(a.velocity.as_slice()),
        }
    }

    /// A drive server for this plant on the preset's drive configuration, with the
    /// preset's real-time watchdog if `watchdog` (`runtime.watchdog_ms`; `None`: off).
    pub fn server(
        preset: &Preset,
        watchdog: Option<f64>,
    ) -> Result<hal::DriveServer<Self>, SimError> {
        let plant = Self::from_preset(preset).map_err(|_| SimError::Unsupported)?;
        hal::DriveServer::new(
            plant,
            preset.drive_config(),
            hal::Identity::new("plant-sim", env!("CARGO_PKG_VERSION")),
            watchdog.map(|w| (w * 1e9).round() as u64),
        )
        .map_err(SimError::Config)
    }

    /// Simulated time, s.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Replaces the friction of one joint (for experiments and tests).
    pub fn set_friction(&mut self, axis: usize, friction: FrictionParams) {
        match &mut self.dynamics {
            Dynamics::OneDof(d) if axis == 0 => *d.friction_mut() = friction,
            Dynamics::OneDof(_) => {}
            Dynamics::Arm(a) => {
                if let Some(f) = a.friction_mut(axis) {
                    *f = friction;
                }
            }
        }
    }
}

/// The transport's faults of a preset (`feedback_dropped`, `feedback_delayed`,
/// `kill`): what the serve loop does with each answer, decided from the command's stamp
/// (the drive's clock). Allocation-free.
#[derive(Debug, Clone, Copy)]
pub struct TransportFaults {
    faults: FaultSchedule,
}

/// What to do with one answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Drill {
    Send,
    Withhold,
    /// Send it late, ns.
    Delay(u64),
    /// The process must die now (SIGKILL), as a drive that crashes.
    Kill,
}

impl TransportFaults {
    pub fn from_preset(preset: &Preset) -> Self {
        Self {
            faults: preset.plant.faults,
        }
    }

    /// Whether there is any transport fault at all.
    pub fn any(&self) -> bool {
        self.faults.iter().any(|f| f.kind.is_transport())
    }

    /// For the command stamped `stamp_ns`.
    pub fn answer(&self, stamp_ns: u64) -> Drill {
        let mut drill = Drill::Send;
        for f in self.faults.iter() {
            match f.kind {
                FaultKind::Kill if stamp_ns >= f.at_ns => return Drill::Kill,
                FaultKind::FeedbackDropped if f.active(stamp_ns) => drill = Drill::Withhold,
                FaultKind::FeedbackDelayed { delay_ns }
                    if f.active(stamp_ns) && drill == Drill::Send =>
                {
                    drill = Drill::Delay(delay_ns);
                }
                _ => {}
            }
        }
        drill
    }
}

impl SimPlant {
    /// Integrates the world from its time to drive time `at_ns` under the held output.
    /// Whole substeps only, bounded to one second so that a long stall cannot hang
    /// the drive.
    fn run_to(&mut self, at_ns: u64) {
        if at_ns <= self.time_ns {
            return;
        }
        let dt_s = (at_ns - self.time_ns) as f64 * 1e-9;
        let from_ns = self.time_ns;
        self.time_ns = at_ns;
        let steps = ((dt_s / self.substep_s).round() as u64).min((1.0 / self.substep_s) as u64);
        let h = self.substep_s;
        let mut u = self.output;
        // A disturbance acts on the plant, not through the drive's output: over the
        // periods that begin inside its window.
        for f in self.faults.iter() {
            if let FaultKind::TorqueStep { value } = f.kind
                && f.active(from_ns)
            {
                u[f.axis] += value;
            }
        }
        if self.per_substep {
            self.run_realistic(steps, h, &u);
        } else {
            match &mut self.dynamics {
                Dynamics::OneDof(d) => {
                    for _ in 0..steps {
                        d.step(u[0], h);
                    }
                }
                Dynamics::Arm(a) => {
                    let mut torque = [0.0; ARM_JOINTS];
                    torque.copy_from_slice(&u[..ARM_JOINTS]);
                    for _ in 0..steps {
                        a.step(&torque, h);
                    }
                }
            }
        }
        self.time_s += steps as f64 * h;
    }

    /// The substeps of [`Self::run_to`] with a current loop or ripple somewhere: the
    /// torque the motor makes is worked out before every substep. `u` holds the drive's
    /// output plus any disturbance; the disturbance (`u − output`) bypasses the drive.
    fn run_realistic(&mut self, steps: u64, h: f64, u: &[f64; MAX_AXES]) {
        let mut x = [0.0; MAX_AXES];
        for _ in 0..steps {
            self.encoder_position(&mut x);
            let mut torque = [0.0; ARM_JOINTS];
            for i in 0..self.axes {
                let made = self.current_loop[i].follow(self.output[i]);
                torque[i] = self.ripple[i].apply(made, x[i]) + (u[i] - self.output[i]);
            }
            match &mut self.dynamics {
                Dynamics::OneDof(d) => d.step(torque[0], h),
                Dynamics::Arm(a) => a.step(&torque, h),
            }
        }
    }
}

impl SimPlant {
    /// The drive's own state, back to rest: the commands in flight and the current
    /// loop's torque (a disabled or stopped drive makes none at once).
    fn clear_drive_state(&mut self) {
        for i in 0..self.axes {
            self.command_delay[i].fill(0.0);
            self.current_loop[i].reset();
        }
    }
}

impl DriveDevice for SimPlant {
    fn configure(&mut self, config: &DriveConfig) -> Result<(), DeviceError> {
        // The server has compared `config` with the preset's; a simulator takes it.
        if config.axes as usize != self.axes {
            return Err(DeviceError::new(
                DeviceErrorKind::Config,
                "axis count differs from the simulated plant's",
            ));
        }
        self.output = [0.0; MAX_AXES];
        self.reset_at_ns = self.time_ns;
        self.enable_began_ns = None;
        self.clear_drive_state();
        self.feedback_primed = false;
        Ok(())
    }

    /// Enabled `plant.enable_delay_s` after the first enabled command; meanwhile the
    /// output stays zero and the plant moves freely under it (no brake is simulated: a
    /// joint under gravity sags meanwhile).
    fn activate(&mut self, at_ns: u64) -> Result<Activation, DeviceError> {
        let began = *self.enable_began_ns.get_or_insert(at_ns);
        if at_ns.saturating_sub(began) >= self.enable_delay_ns {
            self.enable_began_ns = None;
            Ok(Activation::Enabled)
        } else {
            Ok(Activation::Pending)
        }
    }

    fn deactivate(&mut self) -> Result<(), DeviceError> {
        self.output = [0.0; MAX_AXES];
        self.enable_began_ns = None;
        self.clear_drive_state();
        Ok(())
    }

    fn safe_stop(&mut self, _reason: Faults, at_ns: u64) {
        self.run_to(at_ns);
        self.output = [0.0; MAX_AXES];
        self.enable_began_ns = None;
        self.clear_drive_state();
    }

    fn write(&mut self, output: &[f64], at_ns: u64) -> Result<Written, DeviceError> {
        self.run_to(at_ns);
        let mut limited = false;
        for i in 0..self.axes {
            let held = output[i].clamp(-self.limit[i], self.limit[i]);
            limited |= held != output[i];
            let r = &self.realism[i];
            let converted = if r.dac_bits > 0 {
                realism::dac(held, r.dac_bits, r.dac_range)
            } else {
                held
            };
            self.output[i] = self.command_delay[i].pass(converted);
        }
        Ok(Written { limited })
    }

    fn read(&mut self, counts: &mut [u32], at_ns: u64) -> Result<(), DeviceError> {
        self.run_to(at_ns);
        let t = self.time_ns;
        for f in self.faults.iter() {
            let cleared = f.duration_ns != u64::MAX && f.at_ns < self.reset_at_ns;
            if f.kind == FaultKind::DeviceError && f.active(t) && !cleared {
                return Err(
                    DeviceError::new(DeviceErrorKind::Encoder, "injected read failure")
                        .on_axis(f.axis),
                );
            }
        }
        let mut x = [0.0; MAX_AXES];
        self.encoder_position(&mut x);
        for i in 0..self.axes {
            let spec = self.encoder[i];
            let mut xi = x[i];
            let r = &self.realism[i];
            if r.cyclic_counts > 0.0 {
                xi += realism::cyclic_error(&spec, xi, r.cyclic_counts, r.cyclic_period_counts);
            }
            if self.noise_counts[i] > 0.0 {
                let n: f64 = StandardNormal.sample(&mut self.rng);
                xi += n * self.noise_counts[i] * spec.resolution();
            }
            let mut jump = 0i64;
            let mut frozen = false;
            for f in self.faults.iter().filter(|f| f.axis == i && f.active(t)) {
                match f.kind {
                    FaultKind::EncoderJump { counts } => jump += counts,
                    FaultKind::NoiseBurst { counts } => {
                        let n: f64 = StandardNormal.sample(&mut self.rng);
                        xi += n * counts * spec.resolution();
                    }
                    FaultKind::EncoderFrozen => frozen = true,
                    _ => {}
                }
            }
            let raw = spec.raw_of(spec.counts_at(xi).wrapping_add(jump));
            counts[i] = match (frozen, self.frozen[i]) {
                (true, Some(held)) => held,
                (true, None) => {
                    self.frozen[i] = Some(raw);
                    raw
                }
                (false, _) => {
                    self.frozen[i] = None;
                    raw
                }
            };
            if !self.feedback_primed {
                self.feedback_delay[i].fill(counts[i]);
            }
            counts[i] = self.feedback_delay[i].pass(counts[i]);
        }
        self.feedback_primed = true;
        Ok(())
    }
}
