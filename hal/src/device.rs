//! The drive API: what a plant simulator, a mock drive or a real drive-I/O adapter
//! implements, and the errors it reports.
//!
//! A [`DriveDevice`] does not decide anything about sessions, sequence numbers, time or
//! the watchdog: the [`DriveServer`](crate::DriveServer) around it does, identically for
//! every transport. The device is told what to do, in this order:
//!
//! ```text
//! configure(agreed)                  at each accepted handshake (after deactivate, if active)
//!   activate(at)                     on the first enabled command (power the stage, release
//!                                    brakes), again on each until it reports `Enabled`
//!     write(output, at) read(at)     once each per command, in that order
//!   deactivate()                     on the first disabled command after enabled ones
//!   safe_stop(reason)                on a fault while active: watchdog, bad command, device error
//! on_error(error)                    after any hook, write or read returned an error
//! shutdown()                         when the drive process stops serving
//! ```
//!
//! `safe_stop` must not fail: it is the last thing between a fault and the motor (a
//! real adapter cuts the torque and applies the brakes). After a fault the device gets
//! no `write` until the next session's `configure`; `read` goes on, so that the
//! controller still sees where the axes are.
//!
//! Time is an input: `at` is the drive's time in ns, from the command stamps. A
//! simulator advances its world to `at` under the output it holds; a real drive
//! ignores it (its world moves by itself) or uses it to check its own clock.

use core::fmt;

use crate::message::{DETAIL_BYTES, DeviceErrorKind, DriveConfig, Faults, WireDeviceError};

/// A failure of the device. `Copy` and allocation-free: made on the real-time path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub struct DeviceError {
    pub kind: DeviceErrorKind,
    /// The axis concerned; `None` for the whole drive.
    pub axis: Option<u8>,
    /// A device-specific code (for example a CiA 402 error code), 0 if none.
    pub code: u32,
    pub detail: &'static str,
}

impl DeviceError {
    pub const fn new(kind: DeviceErrorKind, detail: &'static str) -> Self {
        Self {
            kind,
            axis: None,
            code: 0,
            detail,
        }
    }

    pub const fn on_axis(mut self, axis: usize) -> Self {
        self.axis = Some(axis as u8);
        self
    }

    pub const fn with_code(mut self, code: u32) -> Self {
        self.code = code;
        self
    }

    /// The form the feedback carries.
    pub fn to_wire(&self) -> WireDeviceError {
        WireDeviceError {
            kind: self.kind as u32,
            axis: self.axis.map_or(WireDeviceError::WHOLE_DRIVE, u32::from),
            code: self.code,
            reserved: 0,
            detail: crate::message::fixed_bytes::<DETAIL_BYTES>(self.detail),
        }
    }
}

impl fmt::Display for DeviceError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.to_wire().fmt(f)
    }
}

/// What a successful write reports.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Written {
    /// The device clamped at least one value to its output limit.
    pub limited: bool,
}

/// What a step of the enable reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    /// Enabled: this command is written, and every one after it.
    Enabled,
    /// Still enabling (a power stage charging, a brake releasing, a fieldbus drive's
    /// state machine a frame per step): nothing is written, the safe output holds, the
    /// feedback says `ENABLING`, and the next enabled command asks again.
    Pending,
}

/// A drive, real or simulated, as the HAL sees it. See the module docs for the order
/// of the calls. Every method that touches hardware can fail.
pub trait DriveDevice {
    /// The handshake agreed on `config` (which the server has already compared with the
    /// drive's own): prepare for it. The device holds its safe output afterwards.
    fn configure(&mut self, config: &DriveConfig) -> Result<(), DeviceError>;

    /// Where the controller's deadlines should fall for this device, ns on
    /// `CLOCK_MONOTONIC` modulo `period_ns` (below it), asked once a session is
    /// configured and sent in the handshake's reply; `None` (the default): anywhere. For
    /// a device whose own clock runs on a grid of its own, e.g. EtherCAT distributed
    /// clocks, whose SYNC0 must come a set time after each command has arrived.
    fn grid_phase_ns(&self, _period_ns: u64) -> Option<u64> {
        None
    }

    /// The controller enables the drive: power the stage, release the brakes. Called
    /// at the first enabled command and, while it answers [`Activation::Pending`], at
    /// each enabled command after it (`at_ns`, the drive time of that command), and
    /// `read` between the calls as always. An enable not done within the agreed
    /// `drive.enable_timeout_ms` of the first call is a device error (timeout) that the
    /// server raises: the device is safe-stopped. Must not block for long: the
    /// controller's exchange waits for it.
    fn activate(&mut self, _at_ns: u64) -> Result<Activation, DeviceError> {
        Ok(Activation::Enabled)
    }

    /// The controller disables the drive: zero output, brakes on, stage off.
    fn deactivate(&mut self) -> Result<(), DeviceError> {
        Ok(())
    }

    /// A fault (`reason`): go to the safe output now, whatever it takes. `at` is the
    /// drive time of the fault.
    fn safe_stop(&mut self, reason: Faults, at_ns: u64);

    /// An operation failed with `error` (called before `safe_stop`).
    fn on_error(&mut self, _error: &DeviceError) {}

    /// The drive process stops serving.
    fn shutdown(&mut self) {}

    /// Applies `output` (one value per agreed axis) from drive time `at_ns` on, until
    /// the next write. Exactly once per command.
    fn write(&mut self, output: &[f64], at_ns: u64) -> Result<Written, DeviceError>;

    /// Latches the raw encoder counters at drive time `at_ns`.
    fn read(&mut self, counts: &mut [u32], at_ns: u64) -> Result<(), DeviceError>;

    /// No message has come for a while (at most the serve loop's `poll`, 10 ms) and the
    /// device is not active: before the first session, between sessions, disabled or
    /// faulted. Keep alive what must be (a fieldbus' cycle, which a drive's own
    /// watchdog expects) with the safe output. Never called while active: the commands
    /// clock an active device. `at_ns` is the transport's clock. A simulator has
    /// nothing to do.
    fn idle(&mut self, _at_ns: u64) -> Result<(), DeviceError> {
        Ok(())
    }
}

/// Every method forwarded, the provided ones too (a boxed EtherCAT drive keeps its SYNC0
/// phase): clippy's `missing_trait_methods` holds this impl to the whole trait.
#[warn(clippy::missing_trait_methods)]
impl<D: DriveDevice + ?Sized> DriveDevice for Box<D> {
    fn configure(&mut self, config: &DriveConfig) -> Result<(), DeviceError> {
        (**self).configure(config)
    }
    fn grid_phase_ns(&self, period_ns: u64) -> Option<u64> {
        (**self).grid_phase_ns(period_ns)
    }
    fn activate(&mut self, at_ns: u64) -> Result<Activation, DeviceError> {
        (**self).activate(at_ns)
    }
    fn deactivate(&mut self) -> Result<(), DeviceError> {
        (**self).deactivate()
    }
    fn safe_stop(&mut self, reason: Faults, at_ns: u64) {
        (**self).safe_stop(reason, at_ns)
    }
    fn on_error(&mut self, error: &DeviceError) {
        (**self).on_error(error)
    }
    fn shutdown(&mut self) {
        (**self).shutdown()
    }
    fn write(&mut self, output: &[f64], at_ns: u64) -> Result<Written, DeviceError> {
        (**self).write(output, at_ns)
    }
    fn read(&mut self, counts: &mut [u32], at_ns: u64) -> Result<(), DeviceError> {
        (**self).read(counts, at_ns)
    }
    fn idle(&mut self, at_ns: u64) -> Result<(), DeviceError> {
        (**self).idle(at_ns)
    }
}

#[cfg(test)]
mod boxed {
    use super::*;

    /// A device whose provided methods all answer differently from the defaults.
    struct Distinct(std::rc::Rc<std::cell::RefCell<Vec<&'static str>>>);

    impl DriveDevice for Distinct {
        fn configure(&mut self, _: &DriveConfig) -> Result<(), DeviceError> {
            self.0.borrow_mut().push("configure");
            Ok(())
        }
        fn grid_phase_ns(&self, period_ns: u64) -> Option<u64> {
            Some(period_ns / 2)
        }
        fn activate(&mut self, _: u64) -> Result<Activation, DeviceError> {
            self.0.borrow_mut().push("activate");
            Ok(Activation::Pending)
        }
        fn deactivate(&mut self) -> Result<(), DeviceError> {
            self.0.borrow_mut().push("deactivate");
            Ok(())
        }
        fn safe_stop(&mut self, _: Faults, _: u64) {
            self.0.borrow_mut().push("safe_stop");
        }
        fn on_error(&mut self, _: &DeviceError) {
            self.0.borrow_mut().push("on_error");
        }
        fn shutdown(&mut self) {
            self.0.borrow_mut().push("shutdown");
        }
        fn write(&mut self, _: &[f64], _: u64) -> Result<Written, DeviceError> {
            self.0.borrow_mut().push("write");
            Ok(Written { limited: true })
        }
        fn read(&mut self, _: &mut [u32], _: u64) -> Result<(), DeviceError> {
            self.0.borrow_mut().push("read");
            Ok(())
        }
        fn idle(&mut self, _: u64) -> Result<(), DeviceError> {
            self.0.borrow_mut().push("idle");
            Ok(())
        }
    }

    #[test]
    fn a_boxed_device_answers_as_the_device_itself_every_method() {
        let calls = std::rc::Rc::default();
        let mut b: Box<dyn DriveDevice> = Box::new(Distinct(std::rc::Rc::clone(&calls)));
        assert_eq!(b.grid_phase_ns(1_000_000), Some(500_000));
        assert!(matches!(b.activate(0), Ok(Activation::Pending)));
        b.deactivate().unwrap();
        b.on_error(&DeviceError::new(DeviceErrorKind::Other, "x"));
        b.idle(0).unwrap();
        b.shutdown();
        b.safe_stop(Faults::empty(), 0);
        assert!(b.write(&[0.0], 0).unwrap().limited);
        b.read(&mut [0], 0).unwrap();
        assert_eq!(
            *calls.borrow(),
            [
                "activate",
                "deactivate",
                "on_error",
                "idle",
                "shutdown",
                "safe_stop",
                "write",
                "read"
            ]
        );
    }
}
