//! The two fixed-size messages that cross the controller/drive boundary.
//!
//! Both are `#[repr(C)]`, `Copy` and free of pointers so that they can live in shared
//! memory unchanged. A receiver never trusts a message: [`DriveCommand::check`] and
//! [`DriveFeedback::check`] validate everything a peer process could get wrong.

// The iceoryx2 derive names the trait unqualified.
#[cfg(feature = "iceoryx2")]
use iceoryx2::prelude::ZeroCopySend;

/// Largest number of axes one message carries. Messages are sized for it; the number
/// in use is carried in each message and fixed at start-up.
pub const MAX_AXES: usize = 6;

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
}

/// Command flag: the drive applies the values. Without it the drive holds its safe
/// output (zero) whatever the values say.
pub const FLAG_ENABLE: u32 = 1 << 0;
/// Command flag: a start-up handshake. The drive answers with its current feedback and
/// does not advance or apply anything.
pub const FLAG_SYNC: u32 = 1 << 1;
const KNOWN_FLAGS: u32 = FLAG_ENABLE | FLAG_SYNC;

/// Feedback status: the last command was applied (enabled and valid).
pub const STATUS_ENABLED: u32 = 1 << 0;
/// Feedback status: the drive is holding its safe output.
pub const STATUS_SAFE_OUTPUT: u32 = 1 << 1;

/// Fault: the command was malformed (axes, mode, flags or a non-finite value).
pub const FAULT_BAD_COMMAND: u32 = 1 << 0;
/// Fault: the command's sequence number did not increase.
pub const FAULT_SEQUENCE: u32 = 1 << 1;
/// Fault: no fresh command arrived within the drive's watchdog time.
pub const FAULT_WATCHDOG: u32 = 1 << 2;
/// Fault: the drive clamped a value to its output limit.
pub const FAULT_LIMITED: u32 = 1 << 3;

/// One command from the controller to the drive, once per control period.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "iceoryx2", derive(iceoryx2::prelude::ZeroCopySend))]
// The wire name both processes must agree on; bump it with any layout change.
#[cfg_attr(feature = "iceoryx2", type_name("tdc::DriveCommand.v1"))]
pub struct DriveCommand {
    /// Strictly increasing per run; the feedback names the one it answers.
    pub seq: u64,
    /// The controller's time of this cycle, ns since the start of the run.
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
#[cfg_attr(feature = "iceoryx2", type_name("tdc::DriveFeedback.v1"))]
pub struct DriveFeedback {
    /// The `seq` of the command this feedback answers.
    pub answers_seq: u64,
    /// The drive's time at which the counts were latched, ns.
    pub stamp_ns: u64,
    /// Number of axes in use.
    pub axes: u32,
    /// `STATUS_*` bits.
    pub status: u32,
    /// `FAULT_*` bits (sticky until the condition clears).
    pub fault: u32,
    /// Always zero.
    pub reserved: u32,
    /// Raw encoder counters as the drive reports them: wrapping, in encoder counts.
    pub counts: [u32; MAX_AXES],
}

const _: () = assert!(core::mem::size_of::<DriveCommand>() == 32 + 8 * MAX_AXES);
const _: () = assert!(core::mem::size_of::<DriveFeedback>() == 32 + 4 * MAX_AXES);
const _: () = assert!(core::mem::align_of::<DriveCommand>() == 8);

/// What is wrong with a message a peer sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum MessageError {
    #[error("axis count {got} does not match the configured {expected}")]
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
}

impl DriveCommand {
    /// A command with every value zero.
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

    /// The start-up handshake command.
    pub const fn sync(seq: u64, mode: CommandMode, axes: usize) -> Self {
        let mut c = Self::zeroed(seq, 0, mode, axes);
        c.flags = FLAG_SYNC;
        c
    }

    pub const fn is_enabled(&self) -> bool {
        self.flags & FLAG_ENABLE != 0
    }

    pub const fn is_sync(&self) -> bool {
        self.flags & FLAG_SYNC != 0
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
        }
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
        Ok(())
    }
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
    fn feedback_check_names_the_wrong_sequence() {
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
    }
}
