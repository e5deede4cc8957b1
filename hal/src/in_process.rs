//! The in-process backend: the device is linked into the controller's process and the
//! [`DriveServer`] is called directly, with the clock this backend is given
//! ([`MonotonicClock`] unless told otherwise). No shared memory, no threads, and the
//! same rules as every other transport, so that a lockstep run is bit-identical to one
//! over shared memory.

use crate::backend::{DriveBackend, ErrorKind, HalError};
use crate::clock::{Clock, MonotonicClock};
use crate::device::DriveDevice;
use crate::message::{DriveCommand, DriveFeedback, SessionReply, SessionRequest};
use crate::server::DriveServer;

#[derive(Debug)]
pub struct InProcess<D, C = MonotonicClock> {
    server: DriveServer<D>,
    clock: C,
}

impl<D: DriveDevice> InProcess<D> {
    pub fn new(server: DriveServer<D>) -> Self {
        Self {
            server,
            clock: MonotonicClock,
        }
    }
}

impl<D: DriveDevice, C: Clock> InProcess<D, C> {
    /// With a clock of the caller's (a test's [`ManualClock`](crate::ManualClock)).
    pub fn with_clock(server: DriveServer<D>, clock: C) -> Self {
        Self { server, clock }
    }

    pub fn server(&self) -> &DriveServer<D> {
        &self.server
    }

    pub fn server_mut(&mut self) -> &mut DriveServer<D> {
        &mut self.server
    }

    pub fn clock(&self) -> &C {
        &self.clock
    }
}

impl<D: DriveDevice, C: Clock> DriveBackend for InProcess<D, C> {
    fn open_session(&mut self, request: &SessionRequest) -> Result<SessionReply, HalError> {
        let reply = self.server.on_session(request, self.clock.now_ns());
        reply
            .check(request)
            .map_err(|e| HalError::new(ErrorKind::Protocol(e), "in-process session reply"))?;
        Ok(reply)
    }

    fn exchange(&mut self, command: &DriveCommand) -> Result<DriveFeedback, HalError> {
        let feedback = self.server.on_command(command, self.clock.now_ns());
        feedback
            .check(self.server.config().axes as usize, command.seq)
            .map_err(|e| HalError::new(ErrorKind::Protocol(e), "in-process feedback"))?;
        Ok(feedback)
    }

    fn peer(&self) -> &str {
        "in-process drive"
    }
}
