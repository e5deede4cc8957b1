//! The drive's end: the API of a drive-I/O process (or of `plant-sim`).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::endpoint::{DEVICE, Endpoint, Incoming, Names};
use super::{IpcConfig, IpcError};
use crate::backend::HalError;
use crate::clock::monotonic_ns;
use crate::device::DriveDevice;
use crate::message::{DriveCommand, DriveFeedback, SessionReply, SessionRequest};
use crate::server::{DriveEvent, DriveServer};

/// How the drive waits for commands. Time itself (how far the device advances, when
/// the watchdog trips) is the [`DriveServer`]'s, the same in both.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// Commands come back to back: spin, then block.
    Lockstep,
    /// Commands come once per period: sleep until shortly before the next is due, then
    /// poll.
    Realtime,
}

/// How [`DeviceEnd::serve`] runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServeSettings {
    pub pacing: Pacing,
    /// Longest block on the listener before the loop looks at the stop flag and the
    /// watchdog again.
    pub poll: Duration,
    /// Real time: wake this long before the next command is due, then poll.
    pub wake_early: Duration,
    /// Real time: poll at most this long past the due time before blocking.
    pub late_poll: Duration,
}

impl ServeSettings {
    pub fn new(pacing: Pacing) -> Self {
        Self {
            pacing,
            poll: Duration::from_millis(10),
            wake_early: Duration::from_micros(200),
            late_poll: Duration::from_micros(300),
        }
    }
}

/// What the serve loop does with one answer, as a [`DeviceEnd::serve_with`] hook
/// decides (fault drills: a drive that goes silent, answers late, or dies).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Answer {
    /// Send it.
    Send,
    /// Do not send it (the command was applied: a lost answer).
    Withhold,
    /// Send it this many ns late (the serve loop waits: a drive that falls behind).
    Delay(u64),
}

/// What a [`DeviceEnd::serve`] run did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ServeReport {
    /// Commands answered.
    pub commands: u64,
    /// Handshakes answered (accepted or refused).
    pub handshakes: u64,
    /// Sessions accepted.
    pub sessions: u64,
    /// Times the watchdog expired.
    pub watchdog_trips: u64,
    /// Time spent busy-polling for the next message, ns.
    pub poll_ns: u64,
}

impl ServeReport {
    /// Busy-polling per command, µs.
    pub fn poll_us_per_command(&self) -> f64 {
        if self.commands == 0 {
            0.0
        } else {
            self.poll_ns as f64 * 1e-3 / self.commands as f64
        }
    }
}

/// The drive's end: the API of a drive-I/O process (or of `plant-sim`).
#[derive(Debug)]
pub struct DeviceEnd {
    ep: Endpoint<DriveFeedback, DriveCommand, SessionReply, SessionRequest>,
}

/// A message for the drive.
// Both are fixed-size messages copied by value off shared memory; boxing the larger
// would put a heap allocation on the serving path.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Received {
    Command(DriveCommand),
    Session(SessionRequest),
}

impl DeviceEnd {
    /// Opens (or creates) the services of `config.service_prefix` and takes the feedback
    /// publisher. Fails with [`IpcError::Taken`] if another drive serves the prefix.
    pub fn open(config: &IpcConfig) -> Result<Self, IpcError> {
        let ep = Endpoint::open(
            config,
            DEVICE,
            &Names {
                out: config.feedback_service(),
                inp: config.command_service(),
                session_out: config.session_reply_service(),
                session_in: config.session_request_service(),
            },
        )?;
        Ok(Self { ep })
    }

    pub fn service_prefix(&self) -> &str {
        &self.ep.prefix
    }

    /// The next message, waiting at most `timeout` (spin-then-block). `Ok(None)` on
    /// timeout. Not validated: hand it to a [`DriveServer`].
    pub fn receive(&mut self, timeout: Duration) -> Result<Option<Received>, HalError> {
        let now = Instant::now();
        Ok(self
            .ep
            .wait_for(now, now + timeout, self.ep.spin, |ep| ep.try_receive_any())?
            .map(|(m, _)| match m {
                Incoming::Cycle(c) => Received::Command(c),
                Incoming::Session(s) => Received::Session(s),
            }))
    }

    /// Sends feedback and wakes the controller. `Ok(false)` if no controller listens.
    pub fn send(&mut self, feedback: &DriveFeedback) -> Result<bool, HalError> {
        Ok(self.ep.send(feedback)? > 0)
    }

    /// Sends a session reply and wakes the controller.
    pub fn send_reply(&mut self, reply: &SessionReply) -> Result<bool, HalError> {
        Ok(self.ep.send_session(reply)? > 0)
    }

    /// Whether a live controller is attached (walks iceoryx2's registry: not per cycle).
    pub fn controller_present(&self) -> bool {
        self.ep.peer_present()
    }

    /// Serves `server` until `stop` is raised, then shuts its device down. Handshakes
    /// and commands go to the server with the `CLOCK_MONOTONIC` time they were seen;
    /// while idle the server's watchdog is polled. `estop` raised (by an
    /// [`EstopWatcher`](super::estop::EstopWatcher) or a signal handler) is taken before
    /// the next message: the server's emergency stop. `on_event` gets the server's events
    /// after each answer is sent (off the critical path; it must not block for long).
    /// Allocation-free per command.
    pub fn serve<D: DriveDevice>(
        &mut self,
        server: &mut DriveServer<D>,
        settings: &ServeSettings,
        stop: &AtomicBool,
        estop: &AtomicBool,
        on_event: &mut dyn FnMut(&DriveEvent),
    ) -> Result<ServeReport, HalError> {
        self.serve_with(server, settings, stop, estop, on_event, &mut |_| {
            Answer::Send
        })
    }

    /// [`serve`](Self::serve), with `answer` deciding for every command's feedback
    /// whether it is sent, withheld or delayed (it sees the command). For fault drills;
    /// allocation-free as long as `answer` is.
    pub fn serve_with<D: DriveDevice>(
        &mut self,
        server: &mut DriveServer<D>,
        settings: &ServeSettings,
        stop: &AtomicBool,
        estop: &AtomicBool,
        on_event: &mut dyn FnMut(&DriveEvent),
        answer: &mut dyn FnMut(&DriveCommand) -> Answer,
    ) -> Result<ServeReport, HalError> {
        let mut report = ServeReport::default();
        let base = Instant::now();
        let base_ns = monotonic_ns();
        let to_instant = |ns: u64| base + Duration::from_nanos(ns.saturating_sub(base_ns));
        let result = loop {
            if stop.load(Ordering::Relaxed) {
                break Ok(());
            }
            // Taken once: the stop holds for the session it hits (a new handshake clears
            // it, as any fault), not for every session after it.
            if estop.swap(false, Ordering::Relaxed) {
                server.emergency_stop();
            }
            let received = match self.wait(server, settings, &mut report, &to_instant) {
                Ok(r) => r,
                Err(e) => break Err(e),
            };
            let now_ns = monotonic_ns();
            if estop.swap(false, Ordering::Relaxed) {
                // Raised while waiting: before the command is applied.
                server.emergency_stop();
            }
            let sent = match received {
                None => {
                    server.poll(now_ns);
                    server.idle(now_ns);
                    Ok(true)
                }
                Some(Incoming::Session(request)) => {
                    report.handshakes += 1;
                    let reply = server.on_session(&request, now_ns);
                    self.send_reply(&reply)
                }
                Some(Incoming::Cycle(command)) => {
                    report.commands += 1;
                    let feedback = server.on_command(&command, now_ns);
                    match answer(&command) {
                        Answer::Send => self.send(&feedback),
                        Answer::Withhold => Ok(true),
                        Answer::Delay(ns) => {
                            crate::clock::sleep_until_ns(monotonic_ns() + ns);
                            self.send(&feedback)
                        }
                    }
                }
            };
            if let Err(e) = sent {
                break Err(e);
            }
            if settings.pacing == Pacing::Realtime {
                self.ep.drain_notifications();
            }
            while let Some(e) = server.pop_event() {
                on_event(&e);
            }
        };
        server.shutdown();
        while let Some(e) = server.pop_event() {
            on_event(&e);
        }
        let stats = server.stats();
        report.sessions = stats.sessions;
        report.watchdog_trips = stats.watchdog_trips;
        result.map(|()| report)
    }

    /// Waits for the next message. Real time: sleeps until `wake_early` before the next
    /// command is due, polls until `late_poll` past it, then blocks; lockstep: spins,
    /// then blocks. Never past the watchdog's deadline or `poll`.
    fn wait<D: DriveDevice>(
        &self,
        server: &DriveServer<D>,
        settings: &ServeSettings,
        report: &mut ServeReport,
        to_instant: &dyn Fn(u64) -> Instant,
    ) -> Result<Option<Incoming<DriveCommand, SessionRequest>>, HalError> {
        let now = Instant::now();
        let mut deadline = now + settings.poll;
        if let Some(w) = server.watchdog_deadline() {
            deadline = deadline.min(to_instant(w) + Duration::from_micros(1));
        }
        let due = match settings.pacing {
            Pacing::Realtime => server.next_command_due().map(to_instant),
            Pacing::Lockstep => None,
        };
        let Some(due) = due else {
            let spin_start = now;
            let got = self
                .ep
                .wait_for(now, deadline, self.ep.spin, |ep| ep.try_receive_any())?;
            let spun = got
                .as_ref()
                .map_or(self.ep.spin, |(_, t)| {
                    t.saturating_duration_since(spin_start)
                })
                .min(self.ep.spin);
            report.poll_ns += spun.as_nanos() as u64;
            return Ok(got.map(|(m, _)| m));
        };
        // Sleep on the absolute clock until shortly before the command is due (a
        // listener's timed wait oversleeps by more than the margin here, and a wake-up
        // by the event costs what this wait exists to avoid). The estimate is the
        // earliest arrival seen, so a command rarely comes sooner; a handshake that does
        // waits at most until then.
        let wake = due
            .checked_sub(settings.wake_early)
            .unwrap_or(now)
            .min(deadline);
        if wake > now {
            if let Some(m) = self.ep.try_receive_any()? {
                return Ok(Some(m));
            }
            crate::clock::sleep_until_ns(monotonic_ns() + (wake - now).as_nanos() as u64);
        }
        let now = Instant::now();
        // Poll until a little past the due time, then block until the deadline.
        let poll_end = (due + settings.late_poll).min(deadline);
        let got = self.ep.wait_for(
            now,
            deadline,
            poll_end.saturating_duration_since(now),
            |ep| ep.try_receive_any(),
        )?;
        let spun_until = got.as_ref().map_or(poll_end, |(_, t)| (*t).min(poll_end));
        report.poll_ns += spun_until.saturating_duration_since(now).as_nanos() as u64;
        Ok(got.map(|(m, _)| m))
    }
}
