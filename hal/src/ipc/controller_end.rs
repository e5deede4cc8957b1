//! The controller's end: a [`DriveBackend`] over shared memory.

use std::time::{Duration, Instant};

use super::endpoint::{CONTROLLER, Endpoint, Names};
use super::{IpcConfig, IpcError};
use crate::backend::{DriveBackend, ErrorKind, HalError};
use crate::message::{DriveCommand, DriveFeedback, SessionReply, SessionRequest};

/// The controller's end: a [`DriveBackend`] over shared memory.
///
/// Open it with [`ControllerEnd::open`], wait for a drive with
/// [`ControllerEnd::wait_for_drive`], then use it like any backend: the handshake
/// ([`DriveBackend::open_session`]) waits up to the start-up timeout, each exchange up to
/// the exchange timeout.
#[derive(Debug)]
pub struct ControllerEnd {
    ep: Endpoint<DriveCommand, DriveFeedback, SessionRequest, SessionReply>,
    axes: usize,
    exchange_timeout: Duration,
    startup_timeout: Duration,
    discarded: u64,
    peer: String,
}

impl ControllerEnd {
    /// Opens (or creates) the services of `config.service_prefix` and takes the command
    /// publisher. Fails with [`IpcError::Taken`] if another controller runs on the prefix.
    pub fn open(
        config: &IpcConfig,
        exchange_timeout: Duration,
        startup_timeout: Duration,
    ) -> Result<Self, IpcError> {
        let ep = Endpoint::open(
            config,
            CONTROLLER,
            &Names {
                out: config.command_service(),
                inp: config.feedback_service(),
                session_out: config.session_request_service(),
                session_in: config.session_reply_service(),
            },
        )?;
        Ok(Self {
            peer: format!("drive on prefix {}", config.service_prefix),
            ep,
            axes: 0,
            exchange_timeout,
            startup_timeout,
            discarded: 0,
        })
    }

    /// Waits up to the start-up timeout until a live drive holds the other ends of the
    /// services, so that the handshake is delivered (without history a message sent
    /// before the peer subscribes is lost). `keep_waiting` is asked every few ms;
    /// `false` gives up early (Ctrl-C, a child drive process that exited).
    pub fn wait_for_drive(&self, mut keep_waiting: impl FnMut() -> bool) -> Result<(), IpcError> {
        let deadline = Instant::now() + self.startup_timeout;
        loop {
            if self.ep.peer_present() {
                return Ok(());
            }
            if Instant::now() >= deadline || !keep_waiting() {
                return Err(IpcError::NoDrive {
                    prefix: self.ep.prefix.clone(),
                    timeout_s: self.startup_timeout.as_secs_f64(),
                });
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Whether a live drive is attached (walks iceoryx2's registry: not per cycle).
    pub fn drive_present(&self) -> bool {
        self.ep.peer_present()
    }

    /// Messages discarded because they did not answer what was waited for (stale or
    /// duplicate feedback, replies to an older handshake).
    pub fn discarded(&self) -> u64 {
        self.discarded
    }

    pub fn service_prefix(&self) -> &str {
        &self.ep.prefix
    }

    fn failure(&self, what: &'static str, gone: &'static str) -> HalError {
        if self.ep.peer_present() {
            HalError::new(ErrorKind::Timeout, what)
        } else {
            HalError::new(ErrorKind::PeerGone, gone)
        }
    }
}

impl DriveBackend for ControllerEnd {
    fn open_session(&mut self, request: &SessionRequest) -> Result<SessionReply, HalError> {
        // A new session: nothing from before it can be an answer.
        self.discarded += self.ep.drain()?;
        if self.ep.send_session(request)? == 0 {
            return Err(self.failure(
                "no drive subscribes to the session service",
                "no drive subscribes to the session service",
            ));
        }
        let mut now = Instant::now();
        let deadline = now + self.startup_timeout;
        loop {
            match self
                .ep
                .wait_for(now, deadline, self.ep.spin, |ep| ep.try_receive_session())?
            {
                Some((reply, _)) if reply.session == request.session => {
                    reply.check(request).map_err(|e| {
                        HalError::new(ErrorKind::Protocol(e), "drive's session reply")
                    })?;
                    // The drive's own axes: what its feedback carries, agreed or not.
                    self.axes = reply.config.axes as usize;
                    return Ok(reply);
                }
                Some((_, t)) => {
                    self.discarded += 1;
                    now = t;
                }
                None => {
                    return Err(self.failure(
                        "the drive did not answer the handshake in time",
                        "the drive is gone",
                    ));
                }
            }
        }
    }

    fn exchange(&mut self, command: &DriveCommand) -> Result<DriveFeedback, HalError> {
        if self.ep.send(command)? == 0 {
            return Err(self.failure(
                "no drive subscribes to the command service",
                "no drive subscribes to the command service",
            ));
        }
        // After the send: off the round trip's critical path.
        let mut now = Instant::now();
        let deadline = now + self.exchange_timeout;
        loop {
            match self
                .ep
                .wait_for(now, deadline, self.ep.spin, |ep| ep.try_receive())?
            {
                Some((fb, _)) if fb.answers_seq == command.seq => {
                    fb.check(self.axes, command.seq)
                        .map_err(|e| HalError::new(ErrorKind::Protocol(e), "drive feedback"))?;
                    return Ok(fb);
                }
                Some((_, t)) => {
                    self.discarded += 1;
                    now = t;
                }
                None => {
                    return Err(
                        self.failure("the drive did not answer in time", "the drive is gone")
                    );
                }
            }
        }
    }

    fn peer(&self) -> &str {
        &self.peer
    }
}
