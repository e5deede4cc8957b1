//! Stage one: the TOML schema as written by people. Every table refuses unknown keys;
//! units are in the key names. Nothing here is trusted until [`crate::validate`] has
//! turned it into runtime parameters.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawPreset {
    /// A short name for reports ("pendulum", "jtm10", ...).
    pub name: String,
    pub drive: RawDrive,
    pub controller: RawController,
    pub trajectory: RawTrajectory,
    pub plant: RawPlant,
    #[serde(default)]
    pub runtime: crate::runtime::RawRuntime,
    /// The EtherCAT drive-I/O process's bus (`ecat-drive`); other drives ignore it.
    pub ethercat: Option<RawEthercat>,
}

/// `[ethercat]`: the MainDevice's interface and, per axis, the SubDevice that drives it.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawEthercat {
    /// The network interface the MainDevice sends on (e.g. "eth1").
    pub interface: String,
    /// How long a frame may take to come back, ms (default 2: two periods at 1 kHz).
    pub pdu_timeout_ms: Option<f64>,
    /// Frames lost in a row that are ridden through, the last inputs held (default 2);
    /// one more is a bus fault.
    pub max_lost_frames: Option<u32>,
    /// Distributed clocks (default false): SYNC0 at the period on every axis'
    /// SubDevice (each must support DC), the reference clock kept on this host's
    /// monotonic clock, and the controller's deadlines placed `sync0_shift_ms` before
    /// each SYNC0 (agreed at the handshake).
    pub distributed_clocks: Option<bool>,
    /// With distributed clocks: SYNC0 this long after each of the controller's
    /// deadlines, ms, above 0 and below the period (default half the period): time for
    /// the command to reach the drive before the drive applies it.
    pub sync0_shift_ms: Option<f64>,
    /// With distributed clocks: this host's time goes to the reference clock every this
    /// many frames (default 1, every frame; at most 1000), in a frame of its own.
    pub dc_sync_every: Option<u32>,
    /// The SubDevices' own process-data watchdog (SM watchdog, ESC registers 0x0400 and
    /// 0x0420), ms: a SubDevice that receives no frame for this long leaves OP and
    /// drops its outputs by itself, whatever became of ecat-drive. Absent: left as the
    /// SubDevice has it.
    pub sm_watchdog_ms: Option<f64>,
    /// One per `[[drive.axis]]`, in the same order.
    pub axis: Vec<RawEthercatAxis>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawEthercatAxis {
    /// Position on the bus, 0 for the SubDevice nearest the MainDevice.
    pub bus_position: u16,
    /// The identity the SubDevice must report (its SII): vendor id and product code.
    pub vendor_id: u32,
    pub product_code: u32,
    /// The motor's rated torque (CiA 402 0x6076, the unit of target and actual torque:
    /// thousandths of it), N·m; absent: read from the drive at start-up.
    pub rated_torque_n_m: Option<f64>,
    /// Position actual value (0x6064) increments per motor revolution.
    pub increments_per_revolution: u32,
    /// Motor revolutions per joint revolution.
    pub gear_ratio: f64,
}

fn hundred() -> u32 {
    100
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawDrive {
    /// "voltage" or "torque".
    pub mode: String,
    /// The longest the drive's enable may take, ms (agreed at the handshake): a
    /// drive with brakes or a fieldbus state machine enables over several cycles.
    #[serde(default = "hundred")]
    pub enable_timeout_ms: u32,
    pub axis: Vec<RawAxis>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawAxis {
    pub name: String,
    /// "rotary" (rad at the joint) or "linear" (m).
    pub encoder: String,
    /// Rotary: lines per motor revolution (read in quadrature: ×4 counts).
    pub encoder_lines: Option<u32>,
    /// Rotary: gear ratio between motor and joint.
    pub gear_ratio: Option<f64>,
    /// Linear: metres per count.
    pub encoder_resolution_m: Option<f64>,
    /// +1 or −1.
    #[serde(default = "one")]
    pub encoder_sign: f64,
    /// Joint position at count zero, rad or m.
    #[serde(default)]
    pub encoder_offset: f64,
    /// Width of the drive's counter, bits.
    #[serde(default = "thirty_two")]
    pub counter_bits: u32,
    /// Largest command magnitude, in the drive's mode unit (V or N·m / N). The
    /// controller saturates to it and the drive clamps to it.
    pub command_limit: f64,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawController {
    pub period_s: f64,
    /// Length of a run, s (the command line's `--duration-s` overrides it).
    pub duration_s: f64,
    /// Tracking statistics count from this time on, s (to leave out a start-up
    /// transient).
    #[serde(default)]
    pub evaluate_from_s: f64,
    /// The law's name, one of `LawKind::ALL` ("tdc", "tdcsa", "tdcge", "tdcgs", "tdcntsm").
    pub law: String,
    /// Optional first-order low-pass of eq. (23)-(24), cut-off in rad/s.
    pub lowpass_cutoff_rad_s: Option<f64>,
    /// A waypoint trajectory succeeds when every joint is within its `goal_tolerance`
    /// no later than this long after its last waypoint's time, s (default 1).
    pub goal_time_s: Option<f64>,
    /// A setpoint stream whose next setpoint has not come for this long ends in a
    /// controlled stop, s (default 0.02: 20 periods at 1 kHz).
    pub setpoint_timeout_s: Option<f64>,
    /// The watch on the time-delay estimate: a joint whose command is at its limit, or
    /// swings across a quarter of its range against (and at least as far as) the last
    /// period's swing, in more than `tde_watch_fraction` of the last
    /// `tde_watch_window_s` faults (`tde_divergence`). Window in s (default 0.2),
    /// fraction in (0, 1] (default 0.5; 1 never trips).
    pub tde_watch_window_s: Option<f64>,
    pub tde_watch_fraction: Option<f64>,
    pub joint: Vec<RawJointGains>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawJointGains {
    /// M̄, command unit per (rad/s² or m/s²).
    pub mbar: f64,
    /// ω_n of the desired error dynamics eq. (4), rad/s (section 3.3, step 2).
    pub natural_frequency_rad_s: f64,
    /// ζ of the desired error dynamics.
    pub damping_ratio: f64,
    /// K_GE of the gradient estimator eq. (18), 1/s (TDCGE only).
    #[serde(default)]
    pub k_ge_per_s: f64,
    /// K_SA of the switching action eq. (28), command unit (TDCSA only).
    #[serde(default)]
    pub k_sa: f64,
    /// φ, the boundary-layer width of sat(s, φ) eq. (29), in units of s (rad/s or m/s).
    #[serde(default)]
    pub phi: f64,
    /// M̄ while the encoder shows the joint stuck, TDCGS only (default: `mbar`), command
    /// unit per (rad/s² or m/s²); within the same stability bound as `mbar`.
    pub mbar_stick: Option<f64>,
    /// TDCGS's stick detector: the joint counts as stuck while its last
    /// `stick_window_periods` positions (2 to 32, default 3) lie within a band of
    /// ± `stick_band_counts` encoder counts (default 0: all on one count). A wider band
    /// takes a slowly moving joint for a stuck one (docs/reproduce.md).
    pub stick_band_counts: Option<f64>,
    pub stick_window_periods: Option<u32>,
    /// TDCNTSM, s = e + (1/β)·sig(ė)^γ and the reaching law K·sat(s/φ): β in (rad/s)^γ
    /// per rad (or (m/s)^γ per m), γ in (1, 2), K in rad/s² (or m/s²), φ in rad (or m).
    pub ntsm_beta: Option<f64>,
    pub ntsm_gamma: Option<f64>,
    pub ntsm_k: Option<f64>,
    pub ntsm_phi: Option<f64>,
    /// Motion envelope, checked every cycle before the command is sent (defaults from
    /// the trajectory and the drive; see `AxisEnvelope`). Soft position limits on the
    /// reference and the measured position, rad or m.
    pub position_min: Option<f64>,
    pub position_max: Option<f64>,
    /// Largest reference speed, rad/s or m/s.
    pub velocity_max: Option<f64>,
    /// Largest reference acceleration, rad/s² or m/s²; also the deceleration of a
    /// controlled stop.
    pub acceleration_max: Option<f64>,
    /// Largest |θd − θ|, rad or m.
    pub following_error_max: Option<f64>,
    /// Largest change of the command, command unit per s.
    pub command_slew_per_s: Option<f64>,
    /// Largest change of the measured position in one period, rad or m (more is an
    /// encoder jump).
    pub feedback_step_max: Option<f64>,
    /// A waypoint trajectory's largest |θd − θ| while it runs, rad or m (default half
    /// of `following_error_max`); more aborts it with a controlled stop.
    pub path_tolerance: Option<f64>,
    /// |θd − θ| at its end for it to succeed, rad or m (default a tenth of
    /// `following_error_max`).
    pub goal_tolerance: Option<f64>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawTrajectory {
    /// "sine" (eq. 21) or "ramped-sine" (eq. 26, 32).
    pub kind: String,
    pub omega_rad_s: f64,
    /// Amplitude for rotary axes, degrees.
    pub amplitude_deg: Option<f64>,
    /// Amplitude for linear axes, millimetres.
    pub amplitude_mm: Option<f64>,
    /// Centre of the motion per joint, rad or m (default: 0 for every joint).
    pub home: Option<Vec<f64>>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawPlant {
    /// "pendulum", "jtm10" or "rrr-arm".
    pub model: String,
    /// Integrator step, s; must divide the control period.
    pub substep_s: f64,
    /// Seed of the sensor noise.
    #[serde(default)]
    pub seed: u64,
    /// Standard deviation of position noise before quantization, counts rms: one value
    /// for every axis or one per axis.
    #[serde(default)]
    pub noise_counts: PerAxis,
    /// Initial joint positions, rad or m (default: the trajectory's start).
    pub initial_position: Option<Vec<f64>>,
    /// How long the simulated drive's enable takes, s (as a power stage charging);
    /// 0: at once. The output is zero meanwhile and no brake holds the plant.
    #[serde(default)]
    pub enable_delay_s: f64,
    pub pendulum: Option<RawPendulum>,
    pub jtm10: Option<RawJtm10>,
    pub rrr_arm: Option<RawRrrArm>,
    pub friction: Vec<RawFriction>,
    /// The seeded spread of every axis' friction per run, a fraction: each axis' dry
    /// levels (Coulomb and stiction together) and its viscous coefficient are each
    /// scaled by a factor drawn uniformly in [1 − spread, 1 + spread] from `seed`
    /// (default 0: the table's values exactly).
    #[serde(default)]
    pub friction_spread: PerAxis,
    /// The encoder's departures from an ideal count (default: none).
    #[serde(default)]
    pub encoder: RawEncoderRealism,
    /// The simulated drive's departures from an ideal actuator (default: none).
    #[serde(default)]
    pub drive: RawDriveRealism,
    /// A compliant transmission between motor and link (default: rigid).
    #[serde(default)]
    pub transmission: RawTransmission,
    /// Faults the simulated drive injects on a schedule (tests and drills); none by
    /// default.
    #[serde(default)]
    pub fault: Vec<RawFault>,
}

/// One value for every axis, or a list of one value per axis.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(untagged)]
pub enum PerAxis {
    All(f64),
    Each(Vec<f64>),
}

impl Default for PerAxis {
    fn default() -> Self {
        Self::All(0.0)
    }
}

/// `[plant.encoder]`: what the encoder adds to the true position before it counts.
/// Every key takes one value for every axis or a list of one per axis.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawEncoderRealism {
    /// Amplitude of the cyclic (interpolation) error, counts (default 0: none).
    pub cyclic_counts: Option<PerAxis>,
    /// Its period, counts (default 4: once per line of an encoder read in quadrature;
    /// harmonic h per motor revolution of an N-line encoder: 4·N/h).
    pub cyclic_period_counts: Option<PerAxis>,
}

/// `[plant.drive]`: the drive between the command and the motor, and the feedback's
/// way back. Every key takes one value for every axis or a list of one per axis.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawDriveRealism {
    /// Whole control periods between a command's arrival and the motor's torque from it
    /// (default 0), at most 8.
    pub command_latency_periods: Option<PerAxis>,
    /// Whole control periods by which the counts answered are old (default 0), at
    /// most 8: the drive answers with the position of that many periods ago.
    pub feedback_latency_periods: Option<PerAxis>,
    /// The current (torque) loop as a first-order lag of this bandwidth, Hz (default 0:
    /// none, the torque follows the command at once).
    pub current_bandwidth_hz: Option<PerAxis>,
    /// Torque ripple, a fraction of the command (default 0).
    pub ripple_fraction: Option<PerAxis>,
    /// Cogging, N·m at the motor (N for a linear motor), amplitude (default 0).
    pub cogging: Option<PerAxis>,
    /// Rotary axes: ripple and cogging cycles per motor revolution (the slot harmonic).
    pub ripple_per_rev: Option<PerAxis>,
    /// Linear axes: the spatial period of ripple and cogging, m (the slot pitch).
    pub ripple_pitch_m: Option<PerAxis>,
    /// Voltage drives: the DAC's resolution, bits (default 0: exact), over
    /// ±`dac_range_v`.
    pub dac_bits: Option<PerAxis>,
    /// Voltage drives: the DAC's full scale, ± V at the motor.
    pub dac_range_v: Option<PerAxis>,
}

/// `[plant.transmission]` (model "rrr-arm"): a two-mass joint, the motor's rotor and the
/// link coupled by the gear's stiffness, damping and backlash; the encoder on the motor.
/// Every key takes one value for every axis or a list of one per axis.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawTransmission {
    /// Torsional stiffness of the gear at the joint (output) side, N·m/rad (default 0:
    /// rigid).
    pub stiffness_n_m_per_rad: Option<PerAxis>,
    /// Its damping at the joint side, N·m·s/rad (default 0).
    pub damping_n_m_s_per_rad: Option<PerAxis>,
    /// Backlash, the whole dead band at the joint side, rad (default 0).
    pub backlash_rad: Option<PerAxis>,
    /// The fraction of the axis' `[[plant.friction]]` that acts on the motor side, in
    /// [0, 1] (default 0: all on the link).
    pub motor_friction_fraction: Option<PerAxis>,
}

/// `[[plant.fault]]`: one fault the simulated drive injects, at a drive time or cycle.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawFault {
    /// "encoder_jump", "encoder_frozen", "noise_burst", "torque_step", "device_error",
    /// "feedback_dropped", "feedback_delayed" or "kill".
    pub kind: String,
    /// The axis it hits (device faults), default 0.
    #[serde(default)]
    pub axis: usize,
    /// When, s of drive time; or `at_cycle`, in control periods. Exactly one.
    pub at_s: Option<f64>,
    pub at_cycle: Option<u64>,
    /// How long, s (frozen, noise burst, torque step, dropped, delayed).
    pub duration_s: Option<f64>,
    /// Counts: the jump (encoder_jump) or the noise's standard deviation (noise_burst).
    pub counts: Option<f64>,
    /// The disturbance, command unit (torque_step).
    pub value: Option<f64>,
    /// How late each answer leaves, ms (feedback_delayed).
    pub delay_ms: Option<f64>,
}

/// The 3-DOF spatial arm (model "rrr-arm"): three geared revolute joints.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawRrrArm {
    /// Motor revolutions per joint revolution, per joint; must equal the axis'
    /// `gear_ratio` (the encoder sits on the motor shaft).
    pub gear_ratio: [f64; 3],
    /// Magnitude of gravity, along −z of the base frame, m/s².
    pub gravity_m_s2: f64,
    /// Rotor inertia per motor, kg·m² (reflected to the joint as gear²·J_m).
    pub motor_inertia_kg_m2: [f64; 3],
    /// Continuous torque rating per motor, N·m.
    pub motor_continuous_torque_n_m: [f64; 3],
    /// Exactly three links, base to tip.
    pub link: Vec<RawArmLink>,
}

/// One link: standard DH parameters of its frame and its rigid body in that frame.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawArmLink {
    pub dh_a_m: f64,
    pub dh_alpha_rad: f64,
    pub dh_d_m: f64,
    /// DH θ = joint angle + offset.
    #[serde(default)]
    pub dh_theta_offset_rad: f64,
    pub mass_kg: f64,
    /// Centre of mass in the link frame.
    pub com_m: [f64; 3],
    /// Inertia tensor about the centre of mass in the link frame's axes (rows).
    pub inertia_kg_m2: [[f64; 3]; 3],
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawPendulum {
    pub mass_kg: f64,
    pub length_m: f64,
    pub gravity_m_s2: f64,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawJtm10 {
    pub mass_kg: f64,
    pub force_constant_n_per_a: f64,
    pub resistance_ohm: f64,
    pub back_emf_v_s_per_m: f64,
}

/// Friction of one joint, at the joint (N·m or N; viscous per rad/s or m/s).
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawFriction {
    pub coulomb: f64,
    /// Breakaway level; at least `coulomb`. Default: equal to `coulomb`.
    pub stiction: Option<f64>,
    #[serde(default)]
    pub viscous: f64,
    /// Stribeck velocity; 0 turns the Stribeck curve off (a step from stiction to
    /// Coulomb at breakaway).
    #[serde(default)]
    pub stribeck_velocity: f64,
}

fn one() -> f64 {
    1.0
}

fn thirty_two() -> u32 {
    32
}
