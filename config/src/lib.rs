//! # config: presets and their validation
//!
//! Users start from the TOML presets in `config/presets/` (the 1-DOF arm of section
//! 3.2, the JTM10 linear motor, the Faraman-AT2 stand-in). Loading is two-staged as in
//! every careful real-time code base: serde reads the text into [`raw`] structs that
//! refuse unknown keys, then [`validate`] checks every value and produces the `Copy`
//! runtime parameters ([`Preset`]) before any loop starts. Every error names the file,
//! the key, the value and what is allowed.
//!
//! `--set key=value` overrides ([`apply_override`]) edit the TOML tree before stage one,
//! so an override is validated exactly like the file.

pub mod arm;
pub mod cli;
pub mod input;
pub mod raw;
pub mod runtime;
pub mod tunable;
mod validate;

use std::path::Path;

pub use validate::validate;

use hal::{CommandMode, EncoderSpec, MAX_AXES};

/// The presets shipped with the service, embedded so that the binaries run without any
/// file. The first is the default.
pub const EMBEDDED: [(&str, &str); 6] = [
    ("pendulum", include_str!("../presets/pendulum.toml")),
    ("jtm10", include_str!("../presets/jtm10.toml")),
    ("faraman-at2", include_str!("../presets/faraman-at2.toml")),
    ("ecat-motor", include_str!("../presets/ecat-motor.toml")),
    ("jtm10-hw", include_str!("../presets/jtm10-hw.toml")),
    (
        "faraman-at2-hw",
        include_str!("../presets/faraman-at2-hw.toml"),
    ),
];

/// A start-up error. Each says where (file, key), what (value) and what is allowed.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {source}")]
    Io {
        file: String,
        source: std::io::Error,
    },
    #[error("{file}: larger than {limit} bytes: a preset is a few KiB of TOML")]
    TooLarge { file: String, limit: u64 },
    /// Not a regular file (a FIFO, a device, a directory).
    #[error(transparent)]
    Input(input::InputError),
    #[error("{file}: not valid TOML: {message}")]
    Syntax { file: String, message: String },
    #[error("{file}: key `{key}`: {message}")]
    Schema {
        file: String,
        key: String,
        message: String,
    },
    #[error("{file}: key `{key}` = {value}: {allowed}")]
    Invalid {
        file: String,
        key: String,
        value: String,
        allowed: String,
    },
    #[error("--set {arg}: {message}")]
    Override { arg: String, message: String },
}

/// The law a run uses. [`LawKind::ALL`] is the one table of the laws: their names in
/// presets, `--set` and on the command line (clap's [`clap::ValueEnum`] is implemented
/// from it), the allowed values an error lists, and the order tools run them in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LawKind {
    /// Eq. (9).
    Tdc,
    /// Eq. (28)-(29).
    Tdcsa,
    /// Eq. (17)-(18), (30)-(31).
    Tdcge,
    /// TDCGE whose time-delay estimate takes `mbar_stick` while the encoder shows the
    /// joint stuck (this project's; see `controller::law`).
    Tdcgs,
    /// TDE with a nonsingular terminal sliding mode (Jin, Lee, Chang and Choi 2009, on
    /// the manifold of Feng, Yu and Man 2002), the literature baseline.
    Tdcntsm,
}

impl LawKind {
    /// Every law, in the order tools list and run them.
    pub const ALL: [Self; 5] = [
        Self::Tdc,
        Self::Tdcsa,
        Self::Tdcge,
        Self::Tdcgs,
        Self::Tdcntsm,
    ];

    /// The law's name in presets and on the command line.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Tdc => "tdc",
            Self::Tdcsa => "tdcsa",
            Self::Tdcge => "tdcge",
            Self::Tdcgs => "tdcgs",
            Self::Tdcntsm => "tdcntsm",
        }
    }

    /// One line on what the law is (the command line's help).
    pub const fn about(self) -> &'static str {
        match self {
            Self::Tdc => "time delay control, eq. (9)",
            Self::Tdcsa => "TDC with switching action, eq. (28)-(29)",
            Self::Tdcge => "TDC with gradient estimator, eq. (17)-(18)",
            Self::Tdcgs => "TDCGE with a larger M̄ while the joint is stuck",
            Self::Tdcntsm => "TDE with a nonsingular terminal sliding mode",
        }
    }

    /// The law named `s`, if any.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|l| l.name() == s)
    }

    /// What an error says is allowed: `one of "tdc", "tdcsa", …`.
    pub fn allowed() -> String {
        let names: Vec<String> = Self::ALL
            .iter()
            .map(|l| format!("{:?}", l.name()))
            .collect();
        format!("one of {}", names.join(", "))
    }

    /// Whether a joint's gains hold everything the law needs (what validation demands
    /// of the law a preset names: K_GE, TDCSA's K_SA and φ, TDCNTSM's gains).
    pub fn runs_with(self, g: &JointGains) -> bool {
        match self {
            Self::Tdc => true,
            Self::Tdcsa => g.k_sa > 0.0 && g.phi > 0.0,
            Self::Tdcge | Self::Tdcgs => g.k_ge > 0.0,
            Self::Tdcntsm => g.ntsm.beta > 0.0 && g.ntsm.gamma > 1.0 && g.ntsm.phi > 0.0,
        }
    }

    /// Whether the law adds the gradient estimate ε̂ of eq. (18) (and needs K_GE).
    pub const fn has_gradient_estimator(self) -> bool {
        matches!(self, Self::Tdcge | Self::Tdcgs)
    }
}

impl core::fmt::Display for LawKind {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// A law name that is none of [`LawKind::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown law {name:?}: {}", LawKind::allowed())]
pub struct UnknownLaw {
    pub name: String,
}

impl core::str::FromStr for LawKind {
    type Err = UnknownLaw;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::parse(s).ok_or_else(|| UnknownLaw { name: s.to_owned() })
    }
}

impl clap::ValueEnum for LawKind {
    fn value_variants<'a>() -> &'a [Self] {
        &Self::ALL
    }

    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        Some(clap::builder::PossibleValue::new(self.name()).help(self.about()))
    }
}

/// Whether an axis moves in rad or in m.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AxisKind {
    Rotary,
    Linear,
}

impl AxisKind {
    /// Display unit and the factor from SI to it.
    pub const fn display(self) -> (&'static str, f64) {
        match self {
            Self::Rotary => ("deg", 180.0 / core::f64::consts::PI),
            Self::Linear => ("mm", 1000.0),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisParams {
    pub name: [u8; 16],
    pub kind: AxisKind,
    pub encoder: EncoderSpec,
    pub command_limit: f64,
    /// The axis as the drive handshake carries it (`encoder` is derived from it).
    pub wire: hal::AxisConfig,
}

impl AxisParams {
    pub fn name(&self) -> &str {
        let end = self
            .name
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(self.name.len());
        core::str::from_utf8(&self.name[..end]).unwrap_or("?")
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveParams {
    pub mode: CommandMode,
    /// The longest an enable may take, ms: 1 to 60 000.
    pub enable_timeout_ms: u32,
    pub axes: usize,
    pub axis: [AxisParams; MAX_AXES],
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointGains {
    pub mbar: f64,
    pub k_d: f64,
    pub k_p: f64,
    pub k_ge: f64,
    pub k_sa: f64,
    pub phi: f64,
    /// M̄ while the joint is stuck (TDCGS), command unit per (rad/s² or m/s²).
    pub mbar_stick: f64,
    /// TDCGS's stick detector: the joint is stuck while its last `stick_window`
    /// positions all lie within a band `stick_band` wide (SI: rad or m).
    pub stick_band: f64,
    /// Positions the stick detector looks at, 2 to [`MAX_STICK_WINDOW`].
    pub stick_window: usize,
    /// TDCNTSM's gains.
    pub ntsm: NtsmGains,
}

/// Most positions TDCGS's stick detector looks at (its window, periods).
pub const MAX_STICK_WINDOW: usize = 32;

/// The gains of TDCNTSM's nonsingular terminal sliding mode, per joint:
/// s = e + (1/β)·sig(ė)^γ, the reaching law K·sat(s/φ). Zero where the preset sets none
/// (the law then refuses to load).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NtsmGains {
    /// β, (rad/s)^γ per rad (or (m/s)^γ per m).
    pub beta: f64,
    /// γ, in (1, 2).
    pub gamma: f64,
    /// K, the reaching gain, rad/s² (or m/s²).
    pub k: f64,
    /// φ, the boundary layer of sat(s/φ), rad (or m).
    pub phi: f64,
}

/// The watch on the time-delay estimate (`controller.tde_watch_window_s`,
/// `controller.tde_watch_fraction`): a joint whose command sat at its limit, or swung
/// across a quarter of its range against the last period's swing, in more than
/// `fraction` of the last `window` periods has a diverged or limit-cycling estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TdeWatch {
    /// The window, periods (at most [`MAX_TDE_WATCH_WINDOW`]).
    pub window: usize,
    /// The fraction of the window that trips, in (0, 1].
    pub fraction: f64,
}

/// The longest window of the time-delay estimate's watch, periods.
pub const MAX_TDE_WATCH_WINDOW: usize = 4096;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerParams {
    pub period_s: f64,
    pub duration_s: f64,
    pub evaluate_from_s: f64,
    pub law: LawKind,
    pub lowpass_cutoff_rad_s: Option<f64>,
    pub joint: [JointGains; MAX_AXES],
    /// The motion envelope of each axis.
    pub envelope: [AxisEnvelope; MAX_AXES],
    /// How long after its last waypoint a trajectory may take to reach its goal, s.
    pub goal_time_s: f64,
    /// A setpoint stream's longest gap before its controlled stop, s.
    pub setpoint_timeout_s: f64,
    /// The watch on the time-delay estimate.
    pub tde_watch: TdeWatch,
}

/// The motion envelope of one axis, SI (rad or m, and the command's unit). Checked every
/// cycle before the command leaves the controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisEnvelope {
    /// Soft limits on the reference and on the measured position. Default: home ± 2 ×
    /// the trajectory's amplitude.
    pub position_min: f64,
    pub position_max: f64,
    /// Reference speed. Default: twice the trajectory's peak.
    pub velocity_max: f64,
    /// Reference acceleration, and the deceleration of a controlled stop. Default:
    /// twice the trajectory's peak.
    pub acceleration_max: f64,
    /// |θd − θ|. Default: 0.05 rad (rotary) or 5 mm (linear).
    pub following_error_max: f64,
    /// |u(k) − u(k−1)| / L. Default: the whole command range per period (no bound:
    /// TDC's command steps where friction reverses and with sensor noise; set it to
    /// what a drive tolerates).
    pub command_slew_per_s: f64,
    /// Largest change of the measured position from one cycle to the next; a larger
    /// one is an encoder jump. Default: twice `velocity_max` over a period plus 16
    /// encoder counts.
    pub feedback_step_max: f64,
    /// A waypoint trajectory's path tolerance (|θd − θ| while it runs) and goal
    /// tolerance (at its end). Defaults: half and a tenth of `following_error_max`.
    pub path_tolerance: f64,
    pub goal_tolerance: f64,
}

impl AxisEnvelope {
    /// No limit at all (unused axes).
    pub const OPEN: Self = Self {
        position_min: f64::NEG_INFINITY,
        position_max: f64::INFINITY,
        velocity_max: f64::INFINITY,
        acceleration_max: f64::INFINITY,
        following_error_max: f64::INFINITY,
        command_slew_per_s: f64::INFINITY,
        feedback_step_max: f64::INFINITY,
        path_tolerance: f64::INFINITY,
        goal_tolerance: f64::INFINITY,
    };
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrajectoryKind {
    /// θd = A sin(ωt), eq. (21).
    Sine,
    /// θd = A (1 − e^(−ωt)) sin(ωt), eq. (26) and (32).
    RampedSine,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajectoryParams {
    pub kind: TrajectoryKind,
    pub omega_rad_s: f64,
    /// SI (rad or m), the same for every joint.
    pub amplitude: f64,
    pub home: [f64; MAX_AXES],
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrictionParams {
    pub coulomb: f64,
    pub stiction: f64,
    pub viscous: f64,
    pub stribeck_velocity: f64,
}

impl FrictionParams {
    pub const NONE: Self = Self {
        coulomb: 0.0,
        stiction: 0.0,
        viscous: 0.0,
        stribeck_velocity: 0.0,
    };
}

// The arm's variant is large, and the others small: boxing it would cost the runtime
// parameters their `Copy` and put them on the heap, and a few hundred bytes copied at
// start-up cost nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlantModel {
    /// The 1-DOF arm of section 3.2: a point mass on a massless rod, gravity.
    Pendulum {
        mass_kg: f64,
        length_m: f64,
        gravity_m_s2: f64,
    },
    /// The JTM10 linear motor, eq. (25).
    Jtm10 {
        mass_kg: f64,
        force_constant_n_per_a: f64,
        resistance_ohm: f64,
        back_emf_v_s_per_m: f64,
    },
    /// The spatial RRR arm standing in for the Faraman-AT2 (section 4.2): waist,
    /// shoulder and elbow of a PUMA-like arm, each joint driven by a motor through a
    /// gear, the command being the motor torque.
    RrrArm {
        /// Motor revolutions per joint revolution, per joint.
        gear_ratio: [f64; ARM_JOINTS],
        /// Magnitude of gravity, m/s², acting along −z of the base frame.
        gravity_m_s2: f64,
        /// Link i is moved by joint i; its frame is the standard DH frame i.
        link: [ArmLink; ARM_JOINTS],
        /// Rotor inertia of each motor (plus whatever turns at motor speed), kg·m².
        motor_inertia_kg_m2: [f64; ARM_JOINTS],
        /// The motors' continuous torque rating, N·m (the drive's peak limit is the
        /// axis' `command_limit`).
        motor_continuous_torque_n_m: [f64; ARM_JOINTS],
    },
}

/// Number of joints of [`PlantModel::RrrArm`].
pub const ARM_JOINTS: usize = 3;

/// One link of the RRR arm: its standard Denavit-Hartenberg parameters and its rigid
/// body, all in the link's own DH frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmLink {
    /// DH a: distance along x_i from z_(i−1) to z_i, m.
    pub dh_a_m: f64,
    /// DH α: angle about x_i from z_(i−1) to z_i, rad.
    pub dh_alpha_rad: f64,
    /// DH d: distance along z_(i−1) from x_(i−1) to x_i, m.
    pub dh_d_m: f64,
    /// DH θ = joint angle + this offset, rad.
    pub dh_theta_offset_rad: f64,
    pub mass_kg: f64,
    /// Centre of mass in frame i, m.
    pub com_m: [f64; 3],
    /// Inertia tensor about the centre of mass, axes of frame i, kg·m² (symmetric).
    pub inertia_kg_m2: [[f64; 3]; 3],
}

impl PlantModel {
    /// The true inertia seen by the command, in command unit per joint acceleration,
    /// where it is a constant: the M of the stability bound 0 < M̄ < 2M.
    pub fn command_inertia(&self) -> Option<f64> {
        match *self {
            Self::Pendulum {
                mass_kg, length_m, ..
            } => Some(mass_kg * length_m * length_m),
            Self::Jtm10 {
                mass_kg,
                force_constant_n_per_a,
                resistance_ohm,
                ..
            } => Some(mass_kg * resistance_ohm / force_constant_n_per_a),
            // Configuration dependent: plant-sim computes M_ii(θ) along a trajectory.
            Self::RrrArm { .. } => None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantParams {
    pub model: PlantModel,
    pub substep_s: f64,
    pub seed: u64,
    /// Position noise before quantization per axis, counts rms.
    pub noise_counts: [f64; MAX_AXES],
    pub initial_position: [f64; MAX_AXES],
    /// How long the simulated drive's enable takes, s.
    pub enable_delay_s: f64,
    pub friction: [FrictionParams; MAX_AXES],
    /// Faults the simulated drive injects on a schedule (`[[plant.fault]]`).
    pub faults: FaultSchedule,
    /// Per axis, how the simulated hardware departs from the ideal plant
    /// (`[plant.encoder]`, `[plant.drive]`, `[plant.transmission]`,
    /// `plant.friction_spread`); [`AxisRealism::IDEAL`] on every axis by default.
    pub realism: [AxisRealism; MAX_AXES],
}

/// Most whole periods of command or feedback latency a simulated drive holds.
pub const MAX_LATENCY_PERIODS: usize = 8;

/// One axis' departures from the ideal plant, validated. Every element is off at its
/// [`Self::IDEAL`] value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisRealism {
    /// Cyclic encoder error: amplitude and period, counts.
    pub cyclic_counts: f64,
    pub cyclic_period_counts: f64,
    /// Whole periods a command waits before it acts (at most [`MAX_LATENCY_PERIODS`]).
    pub command_latency: usize,
    /// Whole periods by which the counts answered are old.
    pub feedback_latency: usize,
    /// Current-loop bandwidth, Hz (0: none).
    pub current_bandwidth_hz: f64,
    /// Torque ripple, a fraction of the command, and cogging, command-side force or
    /// torque at the motor (N·m or N), on one spatial harmonic.
    pub ripple_fraction: f64,
    pub cogging: f64,
    /// The ripple's period in joint units (rad at the joint or m); 0 when neither ripple
    /// nor cogging is set.
    pub ripple_period: f64,
    /// DAC resolution, bits (0: exact), over ± `dac_range`, command unit.
    pub dac_bits: u32,
    pub dac_range: f64,
    /// Two-mass transmission: stiffness (0: rigid), N·m/rad, damping, N·m·s/rad, and
    /// the whole backlash band, rad, all at the joint side.
    pub stiffness: f64,
    pub damping: f64,
    pub backlash: f64,
    /// The fraction of the friction acting on the motor side.
    pub motor_friction_fraction: f64,
    /// Half width of the friction's seeded spread per run, a fraction.
    pub friction_spread: f64,
}

impl AxisRealism {
    /// The ideal axis: every element off.
    pub const IDEAL: Self = Self {
        cyclic_counts: 0.0,
        cyclic_period_counts: 4.0,
        command_latency: 0,
        feedback_latency: 0,
        current_bandwidth_hz: 0.0,
        ripple_fraction: 0.0,
        cogging: 0.0,
        ripple_period: 0.0,
        dac_bits: 0,
        dac_range: 0.0,
        stiffness: 0.0,
        damping: 0.0,
        backlash: 0.0,
        motor_friction_fraction: 0.0,
        friction_spread: 0.0,
    };

    /// Whether the transmission is compliant (a two-mass joint).
    pub fn two_mass(&self) -> bool {
        self.stiffness > 0.0
    }

    /// Whether there is ripple or cogging.
    pub fn ripple(&self) -> bool {
        self.ripple_fraction != 0.0 || self.cogging != 0.0
    }
}

/// Most faults one preset schedules.
pub const MAX_FAULTS: usize = 8;

/// What an injected fault does. Device faults act in the simulated drive's device;
/// transport faults in its serve loop (what goes on the wire).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultKind {
    /// From `at` on, the axis' counts are off by `counts` (a slipped encoder).
    EncoderJump { counts: i64 },
    /// For `duration`, the axis' counts stay what they were at `at`.
    EncoderFrozen,
    /// For `duration`, extra Gaussian noise of this standard deviation, counts.
    NoiseBurst { counts: f64 },
    /// For `duration`, this much is added to the axis' applied command (an external
    /// disturbance; the feedback does not report it).
    TorqueStep { value: f64 },
    /// From `at` on, the axis' encoder read fails (a device error).
    DeviceError,
    /// For `duration`, commands are taken but not answered.
    FeedbackDropped,
    /// For `duration`, every answer leaves this much late, ns.
    FeedbackDelayed { delay_ns: u64 },
    /// At `at`, the drive process kills itself (SIGKILL).
    Kill,
}

impl FaultKind {
    /// The preset's name of the kind.
    pub const fn name(&self) -> &'static str {
        match self {
            Self::EncoderJump { .. } => "encoder_jump",
            Self::EncoderFrozen => "encoder_frozen",
            Self::NoiseBurst { .. } => "noise_burst",
            Self::TorqueStep { .. } => "torque_step",
            Self::DeviceError => "device_error",
            Self::FeedbackDropped => "feedback_dropped",
            Self::FeedbackDelayed { .. } => "feedback_delayed",
            Self::Kill => "kill",
        }
    }

    /// Whether the serve loop (not the device) applies it.
    pub const fn is_transport(&self) -> bool {
        matches!(
            self,
            Self::FeedbackDropped | Self::FeedbackDelayed { .. } | Self::Kill
        )
    }
}

/// One scheduled fault, on the drive's clock (the command stamps, ns).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScheduledFault {
    pub kind: FaultKind,
    pub axis: usize,
    pub at_ns: u64,
    /// For the kinds that last; `u64::MAX` for those that stay (jump, device error).
    pub duration_ns: u64,
}

impl ScheduledFault {
    /// Whether drive time `t_ns` lies in the fault's window.
    pub fn active(&self, t_ns: u64) -> bool {
        t_ns >= self.at_ns && t_ns - self.at_ns < self.duration_ns
    }
}

/// The faults of a preset, in the order given. `Copy`, fixed size.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FaultSchedule {
    faults: [Option<ScheduledFault>; MAX_FAULTS],
}

impl FaultSchedule {
    pub const NONE: Self = Self {
        faults: [None; MAX_FAULTS],
    };

    pub(crate) fn push(&mut self, fault: ScheduledFault) -> bool {
        match self.faults.iter_mut().find(|f| f.is_none()) {
            Some(slot) => {
                *slot = Some(fault);
                true
            }
            None => false,
        }
    }

    pub fn iter(&self) -> impl Iterator<Item = &ScheduledFault> {
        self.faults.iter().flatten()
    }

    pub fn is_empty(&self) -> bool {
        self.faults[0].is_none()
    }
}

/// A validated preset: everything a run needs, `Copy`, no heap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Preset {
    pub name: [u8; 32],
    pub drive: DriveParams,
    pub controller: ControllerParams,
    pub trajectory: TrajectoryParams,
    pub plant: PlantParams,
    pub runtime: runtime::RuntimeParams,
    /// The `[ethercat]` section, if the preset has one.
    pub ethercat: Option<EthercatParams>,
}

/// The EtherCAT bus of an `ecat-drive` process (`[ethercat]`). `Copy`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EthercatParams {
    /// The interface name, NUL-padded (Linux names are at most 15 bytes).
    pub interface: [u8; 16],
    pub pdu_timeout_ns: u64,
    pub max_lost_frames: u32,
    pub distributed_clocks: bool,
    /// With distributed clocks: SYNC0 this long after each of the controller's
    /// deadlines, ns (0 without).
    pub sync0_shift_ns: u64,
    /// With distributed clocks: frames between two writes of this host's time to the
    /// reference clock (1: every frame).
    pub dc_sync_every: u32,
    /// The period, ns (`controller.period_s`): SYNC0's cycle.
    pub period_ns: u64,
    /// The SM watchdog to set, in 100 µs units (register 0x0420 with the divider 0x0400
    /// at 100 µs); `None`: leave the SubDevices' own.
    pub sm_watchdog_100us: Option<u16>,
    pub axis: [EthercatAxis; MAX_AXES],
}

/// One axis' SubDevice.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EthercatAxis {
    pub bus_position: u16,
    pub vendor_id: u32,
    pub product_code: u32,
    /// N·m; `None`: read 0x6076 at start-up.
    pub rated_torque_n_m: Option<f64>,
    pub increments_per_revolution: u32,
    pub gear_ratio: f64,
}

impl EthercatParams {
    pub fn interface(&self) -> &str {
        let end = self.interface.iter().position(|&b| b == 0).unwrap_or(16);
        core::str::from_utf8(&self.interface[..end]).unwrap_or("?")
    }
}

impl Preset {
    pub fn name(&self) -> &str {
        let end = self
            .name
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(self.name.len());
        core::str::from_utf8(&self.name[..end]).unwrap_or("?")
    }

    pub fn axes(&self) -> usize {
        self.drive.axes
    }

    /// The drive-relevant part of this preset, as both ends of the drive boundary must
    /// agree on it: period, mode, axes with their encoders and limits, and a digest.
    pub fn drive_config(&self) -> hal::DriveConfig {
        let mut axis = [hal::AxisConfig::ZERO; MAX_AXES];
        for (i, a) in axis.iter_mut().enumerate().take(self.axes()) {
            *a = self.drive.axis[i].wire;
        }
        let mut config = hal::DriveConfig {
            protocol: hal::message::PROTOCOL_VERSION,
            axes: self.axes() as u32,
            mode: self.drive.mode as u32,
            enable_timeout_ms: self.drive.enable_timeout_ms,
            period_ns: (self.controller.period_s * 1e9).round() as u64,
            digest: 0,
            axis,
        };
        config.digest = drive_digest(&config);
        config
    }
}

/// SHA-256 (first 8 bytes) of a canonical text of the drive-relevant values: one
/// `key=value` line per field, in the preset's keys and units.
fn drive_digest(config: &hal::DriveConfig) -> u64 {
    use sha2::Digest as _;
    use std::fmt::Write as _;
    let mut text = String::new();
    let _ = writeln!(text, "protocol={}", config.protocol);
    let _ = writeln!(text, "controller.period_ns={}", config.period_ns);
    let _ = writeln!(text, "drive.mode={}", config.mode);
    let _ = writeln!(text, "drive.enable_timeout_ms={}", config.enable_timeout_ms);
    for (i, a) in config.axes().iter().enumerate() {
        let _ = writeln!(
            text,
            "drive.axis[{i}]: name={:?} encoder={} lines={} quadrature={} counter_bits={} \
             gear_ratio={:e} resolution_m={:e} sign={:e} offset={:e} command_limit={:e}",
            a.name(),
            a.encoder,
            a.encoder_lines,
            a.quadrature,
            a.counter_bits,
            a.gear_ratio,
            a.resolution_m,
            a.sign,
            a.offset,
            a.command_limit
        );
    }
    let hash = sha2::Sha256::digest(text.as_bytes());
    let mut first = [0u8; 8];
    first.copy_from_slice(&hash[..8]);
    u64::from_be_bytes(first)
}

/// Where a preset's text comes from.
#[derive(Debug, Clone)]
pub struct Source {
    /// Shown in every error: a path or `<embedded NAME>`.
    pub label: String,
    pub text: String,
}

impl Source {
    /// Largest preset file read, bytes: the shipped presets are a few KiB; a larger
    /// file (or a device such as `/dev/zero`) is refused before it is read whole.
    pub const MAX_BYTES: u64 = 1 << 20;

    pub fn file(path: &Path) -> Result<Self, ConfigError> {
        let label = path.display().to_string();
        let bytes = input::read_bounded(path, Self::MAX_BYTES).map_err(|e| match e {
            input::InputError::Io { file, source } => ConfigError::Io { file, source },
            input::InputError::TooLarge { file, .. } => ConfigError::TooLarge {
                file,
                limit: Self::MAX_BYTES,
            },
            e => ConfigError::Input(e),
        })?;
        let text = String::from_utf8(bytes).map_err(|e| ConfigError::Syntax {
            file: label.clone(),
            message: format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()),
        })?;
        Ok(Self { label, text })
    }

    /// An embedded preset by name (see [`EMBEDDED`]).
    pub fn embedded(name: &str) -> Option<Self> {
        EMBEDDED
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(n, t)| Self {
                label: format!("<embedded {n}>"),
                text: (*t).to_owned(),
            })
    }
}

/// What a command line selects: a preset file, or else an embedded preset by name, with
/// `--set` overrides. Used by every binary so that they all read presets alike.
pub fn load_selected(
    file: Option<&Path>,
    embedded: &str,
    overrides: &[String],
) -> Result<Preset, ConfigError> {
    load(&select(file, embedded)?, overrides)
}

/// The source a command line selects: a preset file, or else an embedded preset by name.
pub fn select(file: Option<&Path>, embedded: &str) -> Result<Source, ConfigError> {
    match file {
        Some(path) => Source::file(path),
        None => Source::embedded(embedded).ok_or_else(|| ConfigError::Override {
            arg: embedded.to_owned(),
            message: format!(
                "no such embedded preset (there are: {})",
                EMBEDDED.map(|(n, _)| n).join(", ")
            ),
        }),
    }
}

/// A `key="value"` override with the value quoted as a TOML string.
pub fn string_override(key: &str, value: &str) -> String {
    format!(
        "{key}=\"{}\"",
        value.replace('\\', "\\\\").replace('"', "\\\"")
    )
}

/// Parses, applies `key=value` overrides, and validates.
pub fn load(source: &Source, overrides: &[String]) -> Result<Preset, ConfigError> {
    let raw = parse(source, overrides)?;
    validate(&raw, &source.label)
}

/// Stage one only: text and overrides into the raw schema.
pub fn parse(source: &Source, overrides: &[String]) -> Result<raw::RawPreset, ConfigError> {
    let file = &source.label;
    let table: toml::Table = toml::from_str(&source.text).map_err(|e| ConfigError::Syntax {
        file: file.clone(),
        message: e.to_string(),
    })?;
    let mut root = toml::Value::Table(table);
    for arg in overrides {
        apply_override(&mut root, arg)?;
    }
    serde_path_to_error::deserialize(root).map_err(|e| ConfigError::Schema {
        file: file.clone(),
        key: e.path().to_string(),
        message: e.inner().to_string(),
    })
}

/// Applies one `dotted.key=value` override to a TOML tree. Array elements are
/// addressed by index (`controller.joint.0.mbar` or `controller.joint[0].mbar`). The
/// value is read as a TOML value (number, boolean, array, quoted string) or, failing
/// that, as a bare string.
pub fn apply_override(root: &mut toml::Value, arg: &str) -> Result<(), ConfigError> {
    let err = |message: String| ConfigError::Override {
        arg: arg.to_owned(),
        message,
    };
    let (key, text) = arg
        .split_once('=')
        .ok_or_else(|| err("expected key=value".into()))?;
    let key = key.trim();
    let path: Vec<String> = key
        .replace('[', ".")
        .replace(']', "")
        .split('.')
        .map(str::to_owned)
        .collect();
    if path.iter().any(String::is_empty) {
        return Err(err(format!("`{key}` is not a dotted key")));
    }
    let value = match toml::from_str::<toml::Table>(&format!("v = {}", text.trim())) {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or(toml::Value::String(text.to_owned())),
        Err(_) => toml::Value::String(text.trim().to_owned()),
    };
    let (last, parents) = path.split_last().ok_or_else(|| err("empty key".into()))?;
    let mut node = root;
    let mut walked = String::new();
    for part in parents {
        if !walked.is_empty() {
            walked.push('.');
        }
        walked.push_str(part);
        // A missing table is created (the schema check that follows refuses any table
        // or key the preset cannot have, naming it); a missing array element is not.
        if let toml::Value::Table(t) = node
            && !t.contains_key(part.as_str())
            && part.parse::<usize>().is_err()
        {
            t.insert(part.clone(), toml::Value::Table(toml::Table::new()));
        }
        if let (toml::Value::Array(a), Ok(i)) = (&*node, part.parse::<usize>())
            && i >= a.len()
        {
            return Err(err(format!(
                "`{walked}`: index {i} out of range (0..{})",
                a.len()
            )));
        }
        node = step(node, part)
            .ok_or_else(|| err(format!("`{walked}` does not exist in the preset")))?;
    }
    match node {
        toml::Value::Table(t) => {
            t.insert(last.clone(), value);
        }
        toml::Value::Array(a) => {
            let i: usize = last
                .parse()
                .map_err(|_| err(format!("`{last}` is not an index")))?;
            let len = a.len();
            *a.get_mut(i)
                .ok_or_else(|| err(format!("index {i} out of range (0..{len})")))? = value;
        }
        _ => return Err(err(format!("`{walked}` is a value, not a table"))),
    }
    Ok(())
}

fn step<'a>(node: &'a mut toml::Value, part: &str) -> Option<&'a mut toml::Value> {
    match node {
        toml::Value::Table(t) => t.get_mut(part),
        toml::Value::Array(a) => a.get_mut(part.parse::<usize>().ok()?),
        _ => None,
    }
}

fn fixed_name<const N: usize>(s: &str) -> [u8; N] {
    let mut out = [0u8; N];
    let n = s.len().min(N);
    out[..n].copy_from_slice(&s.as_bytes()[..n]);
    out
}
