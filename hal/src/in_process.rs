//! The in-process backend: the device is linked into the controller's process and
//! advances one control period per exchange. No shared memory, no threads; the same
//! [`DeviceServer`] rules as every other backend, so results are bit-identical to a
//! lockstep run over shared memory.

use crate::backend::{DriveBackend, ErrorKind, HalError};
use crate::device::{Advance, DeviceServer, DriveDevice};
use crate::message::{DriveCommand, DriveFeedback};

#[derive(Debug)]
pub struct InProcess<D> {
    server: DeviceServer<D>,
}

impl<D: DriveDevice> InProcess<D> {
    pub fn new(device: D, period_s: f64) -> Self {
        Self {
            server: DeviceServer::new(device, period_s),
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
        let feedback = self.server.answer(command, Advance::Period);
        feedback
            .check(self.server.device().axes(), command.seq)
            .map_err(|e| HalError::new(ErrorKind::Protocol(e), "in-process feedback"))?;
        Ok(feedback)
    }
}
