//! The controller's view of its drives: a handshake, then one exchange per cycle.

use crate::message::{DriveCommand, DriveFeedback, MessageError, SessionReply, SessionRequest};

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
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HalError {
    pub kind: ErrorKind,
    pub detail: &'static str,
}

impl core::fmt::Display for HalError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match &self.kind {
            ErrorKind::Timeout => f.write_str("timeout")?,
            ErrorKind::PeerGone => f.write_str("drive gone")?,
            ErrorKind::Protocol(e) => write!(f, "protocol error ({e})")?,
            ErrorKind::Transport => f.write_str("transport error")?,
        }
        write!(f, ": {}", self.detail)
    }
}

impl std::error::Error for HalError {}

impl HalError {
    pub const fn new(kind: ErrorKind, detail: &'static str) -> Self {
        Self { kind, detail }
    }
}

/// The controller's side of a drive. Opening a backend (a service, a device) is not
/// part of this trait; each backend has its own setup.
///
/// Implementations validate what they return: the reply with
/// [`SessionReply::check`], every feedback with [`DriveFeedback::check`] against the
/// command it answers.
pub trait DriveBackend {
    /// The handshake: asks the drive to begin a session with `request.config`. Waits
    /// up to the backend's start-up timeout.
    fn open_session(&mut self, request: &SessionRequest) -> Result<SessionReply, HalError>;

    /// Sends `command` and waits for its answer.
    fn exchange(&mut self, command: &DriveCommand) -> Result<DriveFeedback, HalError>;

    /// Who answers, for messages: `in-process drive`, `drive on prefix lab1`.
    fn peer(&self) -> &str;
}

impl<B: DriveBackend + ?Sized> DriveBackend for &mut B {
    fn open_session(&mut self, request: &SessionRequest) -> Result<SessionReply, HalError> {
        (**self).open_session(request)
    }
    fn exchange(&mut self, command: &DriveCommand) -> Result<DriveFeedback, HalError> {
        (**self).exchange(command)
    }
    fn peer(&self) -> &str {
        (**self).peer()
    }
}

impl<B: DriveBackend + ?Sized> DriveBackend for Box<B> {
    fn open_session(&mut self, request: &SessionRequest) -> Result<SessionReply, HalError> {
        (**self).open_session(request)
    }
    fn exchange(&mut self, command: &DriveCommand) -> Result<DriveFeedback, HalError> {
        (**self).exchange(command)
    }
    fn peer(&self) -> &str {
        (**self).peer()
    }
}
