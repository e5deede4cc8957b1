//! The one per-cycle operation the controller needs from its drives.

use crate::message::{DriveCommand, DriveFeedback, MessageError};

/// What generic code can act on when an exchange fails.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum ErrorKind {
    /// No answer within the backend's timeout.
    Timeout,
    /// The peer process is gone (or never came).
    PeerGone,
    /// The peer answered with a message that fails validation.
    Protocol(MessageError),
    /// The transport itself failed (shared memory, notification).
    Transport,
}

/// A failed exchange. `Copy` and allocation-free: it is made on the real-time path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("{kind:?}: {detail}")]
pub struct HalError {
    pub kind: ErrorKind,
    pub detail: &'static str,
}

impl HalError {
    pub const fn new(kind: ErrorKind, detail: &'static str) -> Self {
        Self { kind, detail }
    }
}

/// The controller's side of a drive: send one command, get the feedback that answers
/// it. Implementations validate the feedback (`DriveFeedback::check`) before returning
/// it. Opening a backend is not part of this trait; each backend has its own setup.
pub trait DriveBackend {
    /// Sends `command` and waits for its answer.
    fn exchange(&mut self, command: &DriveCommand) -> Result<DriveFeedback, HalError>;
}

impl<B: DriveBackend + ?Sized> DriveBackend for &mut B {
    fn exchange(&mut self, command: &DriveCommand) -> Result<DriveFeedback, HalError> {
        (**self).exchange(command)
    }
}

impl<B: DriveBackend + ?Sized> DriveBackend for Box<B> {
    fn exchange(&mut self, command: &DriveCommand) -> Result<DriveFeedback, HalError> {
        (**self).exchange(command)
    }
}
