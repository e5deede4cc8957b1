//! The fixed-size messages that cross the controller/drive boundary.
//!
//! Per cycle: [`DriveCommand`] (controller → drive) and [`DriveFeedback`] (drive →
//! controller). Once per session, the handshake: [`SessionRequest`] carrying the
//! controller's [`DriveConfig`], answered by a [`SessionReply`] carrying the drive's
//! own configuration, its identity and the first feedback (see [`crate::handshake`]).
//!
//! All are `#[repr(C)]`, `Copy` and free of pointers so that they can live in shared
//! memory unchanged. A receiver never trusts a message: [`DriveCommand::check`] and
//! [`DriveFeedback::check`] validate everything a peer process could get wrong.

use core::fmt;

// The iceoryx2 derive names the trait unqualified.
#[cfg(feature = "iceoryx2")]
use iceoryx2::prelude::ZeroCopySend;

/// Largest number of axes one message carries. Messages are sized for it; the number
/// in use is carried in each message and agreed at the handshake.
pub const MAX_AXES: usize = 6;

/// Version of the drive protocol. Both ends must speak the same one; it is part of the
/// handshake and of the wire type names.
pub const PROTOCOL_VERSION: u32 = 4;

/// What the per-axis command values mean.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
#[repr(u32)]
pub enum CommandMode {
    /// Armature voltage, V (a voltage-driven amplifier such as the JTM10's).
    Voltage = 1,
    /// Torque (N·m) or force (N) at the actuator, as the drive defines its axis.
    Torque = 2,
}

impl CommandMode {
    /// Decodes the raw wire value.
    pub const fn from_raw(raw: u32) -> Option<Self> {
        match raw {
            1 => Some(Self::Voltage),
            2 => Some(Self::Torque),
            _ => None,
        }
    }

    /// The unit of one command value, for reports.
    pub const fn unit(self) -> &'static str {
        match self {
            Self::Voltage => "V",
            Self::Torque => "N·m",
        }
    }

    /// The preset's spelling.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Voltage => "voltage",
            Self::Torque => "torque",
        }
    }
}

/// Command flag: the drive applies the values. Without it the drive holds its safe
/// output (zero) whatever the values say.
pub const FLAG_ENABLE: u32 = 1 << 0;
const KNOWN_FLAGS: u32 = FLAG_ENABLE;

bitflags::bitflags! {
    /// Feedback status.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
    pub struct Status: u32 {
        /// The last command was applied (enabled and valid).
        const ENABLED = 1 << 0;
        /// The drive is holding its safe output.
        const SAFE_OUTPUT = 1 << 1;
        /// The drive is enabling (a power stage charging, a brake releasing, a
        /// fieldbus drive's state machine a frame per step): the enabled command was
        /// not applied, the safe output holds, and the enable goes on with the next
        /// enabled command, for at most the agreed `drive.enable_timeout_ms`.
        const ENABLING = 1 << 2;
    }
}

bitflags::bitflags! {
    /// Why a drive refuses commands or clamps them. Sticky for the session: cleared
    /// only by a new handshake (and [`Faults::LIMITED`], a warning, per command).
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
    pub struct Faults: u32 {
        /// A command was malformed (axes, mode, flags or a non-finite value).
        const BAD_COMMAND = 1 << 0;
        /// A command's sequence number or stamp did not increase.
        const SEQUENCE = 1 << 1;
        /// No fresh command arrived within the drive's watchdog time.
        const WATCHDOG = 1 << 2;
        /// The drive clamped a value to its output limit (a warning, not a fault).
        const LIMITED = 1 << 3;
        /// The device failed (bus, amplifier, encoder…): see the feedback's `error`.
        const DEVICE = 1 << 4;
        /// A command came outside an agreed session (no handshake, or a refused one).
        const NO_SESSION = 1 << 5;
        /// The emergency stop was raised (the e-stop event, or a signal to the drive).
        const EMERGENCY_STOP = 1 << 6;
    }
}

impl Faults {
    /// The faults that stop a controller (everything but the `LIMITED` warning).
    pub fn stopping(self) -> Self {
        self.difference(Self::LIMITED)
    }
}

impl fmt::Display for Faults {
    /// Lower-case names joined by `, ` (`watchdog, device`), `none` when empty.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_empty() {
            return f.write_str("none");
        }
        for (i, (name, _)) in self.iter_names().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            for c in name.chars() {
                let c = if c == '_' {
                    ' '
                } else {
                    c.to_ascii_lowercase()
                };
                fmt::Write::write_char(f, c)?;
            }
        }
        let unknown = self.bits() & !Self::all().bits();
        if unknown != 0 {
            write!(
                f,
                "{}unknown {unknown:#x}",
                if self.0.0 & Self::all().bits() != 0 {
                    ", "
                } else {
                    ""
                }
            )?;
        }
        Ok(())
    }
}

impl fmt::Display for Status {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        bitflags::parser::to_writer(self, f)
    }
}

/// What went wrong in a device, as generic code can act on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
#[repr(u32)]
pub enum DeviceErrorKind {
    /// The fieldbus or the link to the drive (lost frames, a bad working counter).
    Bus = 1,
    /// The amplifier or power stage (overcurrent, undervoltage, a drive fault code).
    Amplifier = 2,
    /// The position sensor (lost encoder, a failed read).
    Encoder = 3,
    /// The device did not answer in time.
    Timeout = 4,
    /// The device cannot take the agreed configuration.
    Config = 5,
    /// Anything else.
    Other = 6,
}

impl DeviceErrorKind {
    pub const fn from_raw(raw: u32) -> Option<Self> {
        Some(match raw {
            1 => Self::Bus,
            2 => Self::Amplifier,
            3 => Self::Encoder,
            4 => Self::Timeout,
            5 => Self::Config,
            6 => Self::Other,
            _ => return None,
        })
    }

    pub const fn name(self) -> &'static str {
        match self {
            Self::Bus => "bus",
            Self::Amplifier => "amplifier",
            Self::Encoder => "encoder",
            Self::Timeout => "timeout",
            Self::Config => "configuration",
            Self::Other => "other",
        }
    }
}

/// Bytes of a device error's detail text on the wire.
pub const DETAIL_BYTES: usize = 48;

/// A device error as the feedback carries it. `kind == 0`: none.
#[repr(C)]
#[derive(Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "iceoryx2", derive(iceoryx2::prelude::ZeroCopySend))]
pub struct WireDeviceError {
    /// Raw [`DeviceErrorKind`]; 0 for no error.
    pub kind: u32,
    /// The axis, or [`WireDeviceError::WHOLE_DRIVE`].
    pub axis: u32,
    /// A device-specific code (for example a CiA 402 error code 0x603F), 0 if none.
    pub code: u32,
    /// Always zero.
    pub reserved: u32,
    /// UTF-8, NUL-padded.
    pub detail: [u8; DETAIL_BYTES],
}

impl WireDeviceError {
    /// `axis` value of an error that concerns the whole drive.
    pub const WHOLE_DRIVE: u32 = u32::MAX;
    pub const NONE: Self = Self {
        kind: 0,
        axis: 0,
        code: 0,
        reserved: 0,
        detail: [0; DETAIL_BYTES],
    };

    pub fn is_none(&self) -> bool {
        self.kind == 0
    }

    pub fn kind(&self) -> Option<DeviceErrorKind> {
        DeviceErrorKind::from_raw(self.kind)
    }

    /// The axis concerned, if one.
    pub fn axis(&self) -> Option<usize> {
        (self.axis != Self::WHOLE_DRIVE).then_some(self.axis as usize)
    }

    /// The detail text (up to the first NUL; invalid UTF-8 shows as `?`).
    pub fn detail(&self) -> &str {
        fixed_str(&self.detail)
    }
}

impl fmt::Debug for WireDeviceError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "WireDeviceError({self})")
    }
}

impl fmt::Display for WireDeviceError {
    /// `axis 0: encoder: injected read failure (code 0x7305)`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_none() {
            return f.write_str("no device error");
        }
        match self.axis() {
            Some(a) => write!(f, "axis {a}: ")?,
            None => f.write_str("drive: ")?,
        }
        match self.kind() {
            Some(k) => f.write_str(k.name())?,
            None => write!(f, "error kind {}", self.kind)?,
        }
        write!(f, ": {}", self.detail())?;
        if self.code != 0 {
            write!(f, " (code {:#06x})", self.code)?;
        }
        Ok(())
    }
}

/// One command from the controller to the drive, once per control period.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "iceoryx2", derive(iceoryx2::prelude::ZeroCopySend))]
// The wire name both processes must agree on; bump it with any layout change.
#[cfg_attr(feature = "iceoryx2", type_name("tdc::DriveCommand.v4"))]
pub struct DriveCommand {
    /// Strictly increasing within a session; the feedback names the one it answers.
    pub seq: u64,
    /// The controller's deadline of this cycle, ns since its session began: a whole
    /// number of periods, strictly increasing. The drive advances by its differences.
    pub stamp_ns: u64,
    /// Raw [`CommandMode`].
    pub mode: u32,
    /// `FLAG_*` bits.
    pub flags: u32,
    /// Number of axes in use (the rest of `value` is zero).
    pub axes: u32,
    /// Always zero; keeps the layout explicit.
    pub reserved: u32,
    /// One command value per axis, in the unit of `mode`.
    pub value: [f64; MAX_AXES],
}

/// One answer from the drive to the controller.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "iceoryx2", derive(iceoryx2::prelude::ZeroCopySend))]
#[cfg_attr(feature = "iceoryx2", type_name("tdc::DriveFeedback.v4"))]
pub struct DriveFeedback {
    /// The `seq` of the command this feedback answers.
    pub answers_seq: u64,
    /// The drive's time at which the counts were latched, ns.
    pub stamp_ns: u64,
    /// Number of axes in use.
    pub axes: u32,
    /// [`Status`] bits.
    pub status: u32,
    /// [`Faults`] bits (sticky until the next session).
    pub fault: u32,
    /// Always zero.
    pub reserved: u32,
    /// Raw encoder counters as the drive reports them: wrapping, in encoder counts.
    pub counts: [u32; MAX_AXES],
    /// The first device error of the session, when `fault` has [`Faults::DEVICE`].
    pub error: WireDeviceError,
}

/// Encoder kind on the wire: a quadrature rotary encoder behind a gear.
pub const ENCODER_ROTARY: u32 = 1;
/// Encoder kind on the wire: a linear scale.
pub const ENCODER_LINEAR: u32 = 2;

/// One axis as both ends must agree on it.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "iceoryx2", derive(iceoryx2::prelude::ZeroCopySend))]
pub struct AxisConfig {
    /// UTF-8, NUL-padded.
    pub name: [u8; 16],
    /// [`ENCODER_ROTARY`] or [`ENCODER_LINEAR`].
    pub encoder: u32,
    /// Rotary: lines per motor revolution (0 for linear).
    pub encoder_lines: u32,
    /// Rotary: counts per line (4 in quadrature; 0 for linear).
    pub quadrature: u32,
    /// Width of the drive's wrapping counter, bits.
    pub counter_bits: u32,
    /// Rotary: motor revolutions per joint revolution (0 for linear).
    pub gear_ratio: f64,
    /// Linear: metres per count (0 for rotary).
    pub resolution_m: f64,
    /// +1 or −1.
    pub sign: f64,
    /// Joint position at count zero, rad or m.
    pub offset: f64,
    /// Largest command magnitude, in the unit of the mode.
    pub command_limit: f64,
}

impl AxisConfig {
    pub const ZERO: Self = Self {
        name: [0; 16],
        encoder: 0,
        encoder_lines: 0,
        quadrature: 0,
        counter_bits: 0,
        gear_ratio: 0.0,
        resolution_m: 0.0,
        sign: 0.0,
        offset: 0.0,
        command_limit: 0.0,
    };

    pub fn name(&self) -> &str {
        fixed_str(&self.name)
    }

    /// The counts ↔ SI relation this axis describes.
    pub fn encoder_spec(&self) -> crate::EncoderSpec {
        let mut spec = if self.encoder == ENCODER_LINEAR {
            crate::EncoderSpec::linear(self.resolution_m)
        } else {
            crate::EncoderSpec::rotary_counts(
                f64::from(self.encoder_lines) * f64::from(self.quadrature),
                self.gear_ratio,
            )
        };
        spec.sign = self.sign;
        spec.offset = self.offset;
        spec.counter_bits = self.counter_bits;
        spec
    }
}

/// Everything controller and drive must agree on before a cycle runs.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "iceoryx2", derive(iceoryx2::prelude::ZeroCopySend))]
pub struct DriveConfig {
    /// [`PROTOCOL_VERSION`] of the sender.
    pub protocol: u32,
    /// Axes in use, 1..=[`MAX_AXES`].
    pub axes: u32,
    /// Raw [`CommandMode`].
    pub mode: u32,
    /// The longest an enable may take, ms (`drive.enable_timeout_ms`): the drive
    /// faults an enable not done by then, the controller too.
    pub enable_timeout_ms: u32,
    /// The control period, ns.
    pub period_ns: u64,
    /// Digest of the drive-relevant part of the sender's effective preset.
    pub digest: u64,
    pub axis: [AxisConfig; MAX_AXES],
}

impl DriveConfig {
    pub fn mode(&self) -> Option<CommandMode> {
        CommandMode::from_raw(self.mode)
    }

    pub fn axes(&self) -> &[AxisConfig] {
        &self.axis[..(self.axes as usize).min(MAX_AXES)]
    }
}

/// Who an end is: a name and a version, for logs and refusals.
#[repr(C)]
#[derive(Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "iceoryx2", derive(iceoryx2::prelude::ZeroCopySend))]
pub struct Identity {
    /// UTF-8, NUL-padded.
    pub name: [u8; 32],
    /// UTF-8, NUL-padded.
    pub version: [u8; 32],
}

impl Identity {
    pub fn new(name: &str, version: &str) -> Self {
        Self {
            name: fixed_bytes(name),
            version: fixed_bytes(version),
        }
    }

    pub fn name(&self) -> &str {
        fixed_str(&self.name)
    }

    pub fn version(&self) -> &str {
        fixed_str(&self.version)
    }
}

impl fmt::Debug for Identity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Identity({self})")
    }
}

impl fmt::Display for Identity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {}", self.name(), self.version())
    }
}

/// The controller's handshake: begin a session with this configuration.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "iceoryx2", derive(iceoryx2::prelude::ZeroCopySend))]
#[cfg_attr(feature = "iceoryx2", type_name("tdc::SessionRequest.v4"))]
pub struct SessionRequest {
    /// Chosen by the controller, echoed by the reply: nothing from an older session is
    /// taken for the answer.
    pub session: u64,
    pub config: DriveConfig,
    pub controller: Identity,
}

/// The drive accepted the session and configured its device.
pub const VERDICT_ACCEPTED: u32 = 1;
/// The drive refused: the configurations differ (compare `config` with the request's).
pub const VERDICT_MISMATCH: u32 = 2;
/// The drive's device failed to configure (see `feedback.error`).
pub const VERDICT_DEVICE_ERROR: u32 = 3;

/// [`SessionReply::grid_phase_ns`]: the drive takes commands at any phase.
pub const NO_GRID_PHASE: u64 = u64::MAX;

/// The drive's answer to a [`SessionRequest`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "iceoryx2", derive(iceoryx2::prelude::ZeroCopySend))]
#[cfg_attr(feature = "iceoryx2", type_name("tdc::SessionReply.v4"))]
pub struct SessionReply {
    /// The request's `session`.
    pub session: u64,
    /// `VERDICT_*`.
    pub verdict: u32,
    /// Always zero.
    pub reserved: u32,
    /// Where the controller's deadlines should fall, ns on `CLOCK_MONOTONIC` modulo the
    /// period (below `config.period_ns`), for a drive whose own clock runs on that grid
    /// (EtherCAT distributed clocks: SYNC0 a set time after each deadline); or
    /// [`NO_GRID_PHASE`]: anywhere. Both ends are on one host (shared memory), so one
    /// clock serves both: the controller only picks its first deadline.
    pub grid_phase_ns: u64,
    /// The drive's own configuration.
    pub config: DriveConfig,
    pub drive: Identity,
    /// The drive's state at the handshake, unmoved: `answers_seq` 0, the positions the
    /// controller starts from.
    pub feedback: DriveFeedback,
}

const _: () = assert!(core::mem::size_of::<DriveCommand>() == 32 + 8 * MAX_AXES);
const _: () = assert!(core::mem::size_of::<WireDeviceError>() == 16 + DETAIL_BYTES);
const _: () =
    assert!(core::mem::size_of::<DriveFeedback>() == 32 + 4 * MAX_AXES + 16 + DETAIL_BYTES);
const _: () = assert!(core::mem::size_of::<AxisConfig>() == 72);
const _: () = assert!(core::mem::size_of::<DriveConfig>() == 32 + 72 * MAX_AXES);
const _: () = assert!(core::mem::align_of::<DriveCommand>() == 8);
const _: () = assert!(core::mem::align_of::<SessionReply>() == 8);

/// What is wrong with a message a peer sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum MessageError {
    #[error("axis count {got} does not match the agreed {expected}")]
    Axes { got: u32, expected: u32 },
    #[error("unknown command mode {0}")]
    Mode(u32),
    #[error("command mode {got:?} but the drive takes {expected:?}")]
    WrongMode {
        got: CommandMode,
        expected: CommandMode,
    },
    #[error("unknown flag bits {0:#x}")]
    Flags(u32),
    #[error("axis {axis} value is not finite")]
    NotFinite { axis: u32 },
    #[error("reserved field is {0}, must be 0")]
    Reserved(u32),
    #[error("feedback answers seq {got}, expected {expected}")]
    Sequence { got: u64, expected: u64 },
    #[error("unknown status bits {0:#x}")]
    Status(u32),
    #[error("unknown fault bits {0:#x}")]
    Fault(u32),
    #[error("session reply for session {got}, expected {expected}")]
    Session { got: u64, expected: u64 },
    #[error("unknown session verdict {0}")]
    Verdict(u32),
    #[error("grid phase {got} ns is not below the period, {period_ns} ns")]
    GridPhase { got: u64, period_ns: u64 },
}

impl DriveCommand {
    /// A command with every value zero, not enabled.
    pub const fn zeroed(seq: u64, stamp_ns: u64, mode: CommandMode, axes: usize) -> Self {
        Self {
            seq,
            stamp_ns,
            mode: mode as u32,
            flags: 0,
            axes: axes as u32,
            reserved: 0,
            value: [0.0; MAX_AXES],
        }
    }

    pub const fn is_enabled(&self) -> bool {
        self.flags & FLAG_ENABLE != 0
    }

    /// Validates a command received from another process against what the drive
    /// serves.
    pub fn check(&self, axes: usize, mode: CommandMode) -> Result<(), MessageError> {
        if self.axes as usize != axes {
            return Err(MessageError::Axes {
                got: self.axes,
                expected: axes as u32,
            });
        }
        let got = CommandMode::from_raw(self.mode).ok_or(MessageError::Mode(self.mode))?;
        if got != mode {
            return Err(MessageError::WrongMode {
                got,
                expected: mode,
            });
        }
        if self.flags & !KNOWN_FLAGS != 0 {
            return Err(MessageError::Flags(self.flags & !KNOWN_FLAGS));
        }
        if self.reserved != 0 {
            return Err(MessageError::Reserved(self.reserved));
        }
        for (axis, v) in self.value.iter().enumerate() {
            if !v.is_finite() {
                return Err(MessageError::NotFinite { axis: axis as u32 });
            }
        }
        Ok(())
    }
}

impl DriveFeedback {
    pub const fn zeroed(axes: usize) -> Self {
        Self {
            answers_seq: 0,
            stamp_ns: 0,
            axes: axes as u32,
            status: 0,
            fault: 0,
            reserved: 0,
            counts: [0; MAX_AXES],
            error: WireDeviceError::NONE,
        }
    }

    pub fn status(&self) -> Status {
        Status::from_bits_retain(self.status)
    }

    pub fn faults(&self) -> Faults {
        Faults::from_bits_retain(self.fault)
    }

    /// Validates feedback received from the drive as the answer to command `seq`.
    pub fn check(&self, axes: usize, seq: u64) -> Result<(), MessageError> {
        if self.axes as usize != axes {
            return Err(MessageError::Axes {
                got: self.axes,
                expected: axes as u32,
            });
        }
        if self.reserved != 0 {
            return Err(MessageError::Reserved(self.reserved));
        }
        if self.answers_seq != seq {
            return Err(MessageError::Sequence {
                got: self.answers_seq,
                expected: seq,
            });
        }
        if self.status & !Status::all().bits() != 0 {
            return Err(MessageError::Status(self.status & !Status::all().bits()));
        }
        if self.fault & !Faults::all().bits() != 0 {
            return Err(MessageError::Fault(self.fault & !Faults::all().bits()));
        }
        Ok(())
    }
}

impl SessionReply {
    /// Validates a reply received from the drive as the answer to `request`. The
    /// configurations themselves are compared by [`crate::handshake::differences`].
    pub fn check(&self, request: &SessionRequest) -> Result<(), MessageError> {
        if self.session != request.session {
            return Err(MessageError::Session {
                got: self.session,
                expected: request.session,
            });
        }
        if !matches!(
            self.verdict,
            VERDICT_ACCEPTED | VERDICT_MISMATCH | VERDICT_DEVICE_ERROR
        ) {
            return Err(MessageError::Verdict(self.verdict));
        }
        if self.reserved != 0 {
            return Err(MessageError::Reserved(self.reserved));
        }
        if self.grid_phase_ns != NO_GRID_PHASE && self.grid_phase_ns >= request.config.period_ns {
            return Err(MessageError::GridPhase {
                got: self.grid_phase_ns,
                period_ns: request.config.period_ns,
            });
        }
        if self.verdict == VERDICT_ACCEPTED {
            self.feedback
                .check(request.config.axes as usize, self.feedback.answers_seq)?;
        }
        Ok(())
    }
}

/// The text of a NUL-padded UTF-8 field.
pub fn fixed_str(bytes: &[u8]) -> &str {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    core::str::from_utf8(&bytes[..end]).unwrap_or("?")
}

/// A NUL-padded field holding `s`, cut at a character boundary if too long.
pub fn fixed_bytes<const N: usize>(s: &str) -> [u8; N] {
    let mut out = [0u8; N];
    let mut n = s.len().min(N);
    while !s.is_char_boundary(n) {
        n -= 1;
    }
    out[..n].copy_from_slice(&s.as_bytes()[..n]);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn command_check_rejects_each_malformed_field() {
        let good = DriveCommand::zeroed(1, 0, CommandMode::Torque, 3);
        assert_eq!(good.check(3, CommandMode::Torque), Ok(()));
        assert!(matches!(
            good.check(2, CommandMode::Torque),
            Err(MessageError::Axes { .. })
        ));
        assert!(matches!(
            good.check(3, CommandMode::Voltage),
            Err(MessageError::WrongMode { .. })
        ));
        let mut c = good;
        c.mode = 7;
        assert_eq!(c.check(3, CommandMode::Torque), Err(MessageError::Mode(7)));
        let mut c = good;
        c.flags = 1 << 9;
        assert_eq!(
            c.check(3, CommandMode::Torque),
            Err(MessageError::Flags(1 << 9))
        );
        let mut c = good;
        c.value[1] = f64::NAN;
        assert_eq!(
            c.check(3, CommandMode::Torque),
            Err(MessageError::NotFinite { axis: 1 })
        );
        let mut c = good;
        c.reserved = 1;
        assert_eq!(
            c.check(3, CommandMode::Torque),
            Err(MessageError::Reserved(1))
        );
    }

    #[test]
    fn feedback_check_names_the_wrong_sequence_and_unknown_bits() {
        let mut f = DriveFeedback::zeroed(1);
        f.answers_seq = 4;
        assert_eq!(f.check(1, 4), Ok(()));
        assert_eq!(
            f.check(1, 5),
            Err(MessageError::Sequence {
                got: 4,
                expected: 5
            })
        );
        f.fault = 1 << 20;
        assert_eq!(f.check(1, 4), Err(MessageError::Fault(1 << 20)));
        f.fault = 0;
        f.status = 1 << 9;
        assert_eq!(f.check(1, 4), Err(MessageError::Status(1 << 9)));
    }

    #[test]
    fn faults_print_by_name() {
        assert_eq!(Faults::empty().to_string(), "none");
        assert_eq!(
            (Faults::WATCHDOG | Faults::DEVICE).to_string(),
            "watchdog, device"
        );
        assert_eq!(Faults::BAD_COMMAND.to_string(), "bad command");
        assert_eq!(
            Faults::from_bits_retain(Faults::SEQUENCE.bits() | 1 << 30).to_string(),
            "sequence, unknown 0x40000000"
        );
    }

    #[test]
    fn a_device_error_prints_axis_kind_detail_and_code() {
        let mut e = WireDeviceError::NONE;
        e.kind = DeviceErrorKind::Encoder as u32;
        e.axis = 2;
        e.code = 0x7305;
        e.detail = fixed_bytes("signal lost");
        assert_eq!(e.to_string(), "axis 2: encoder: signal lost (code 0x7305)");
        e.axis = WireDeviceError::WHOLE_DRIVE;
        e.code = 0;
        assert_eq!(e.to_string(), "drive: encoder: signal lost");
    }

    #[test]
    fn fixed_bytes_cuts_at_a_character_boundary() {
        let b: [u8; 4] = fixed_bytes("abcé");
        assert_eq!(fixed_str(&b), "abc");
    }
}
