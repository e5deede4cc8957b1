//! The in-process backend: the device is linked into the controller's process and
//! advances by the time between two commands' stamps: one control period per exchange
//! in lockstep, and the skipped periods too when a real-time loop skips after an
//! overrun. No shared memory, no threads; the same
//! [`DeviceServer`] rules as every other backend, so results are bit-identical to a
//! lockstep run over shared memory.

use crate::backend::{DriveBackend, ErrorKind, HalError};
use crate::device::{Advance, DeviceServer, DriveDevice};
use crate::message::{DriveCommand, DriveFeedback};

#[derive(Debug)]
pub struct InProcess<D> {
    server: DeviceServer<D>,
    last_stamp_ns: Option<u64>,
}

impl<D: DriveDevice> InProcess<D> {
    pub fn new(device: D, period_s: f64) -> Self {
        Self {
            server: DeviceServer::new(device, period_s),
            last_stamp_ns: None,
        }
    }

    pub fn server(&self) -> &DeviceServer<D> {
        &self.server
    }

    pub fn server_mut(&mut self) -> &mut DeviceServer<D> {
        &mut self.server
    }
}

impl<D: DriveDevice> DriveBackend for InProcess<D> {
    fn exchange(&mut self, command: &DriveCommand) -> Result<DriveFeedback, HalError> {
        let advance = match self.last_stamp_ns {
            Some(last) if command.stamp_ns > last + self.server.period_ns() => {
                Advance::Elapsed((command.stamp_ns - last) as f64 * 1e-9)
            }
            _ => Advance::Period,
        };
        if !command.is_sync() {
            self.last_stamp_ns = Some(command.stamp_ns);
        }
        let feedback = self.server.answer(command, advance);
        feedback
            .check(self.server.device().axes(), command.seq)
            .map_err(|e| HalError::new(ErrorKind::Protocol(e), "in-process feedback"))?;
        Ok(feedback)
    }
}
