//! A serving controller between sessions: a fault ended the session and disabled the
//! drive; the service stays up, faulted, answering status, until a reset and an enable
//! open a new session with the drive (a new handshake), or a stop ends the process.
//!
//! `faulted → (reset) → disabled → (enable) → handshake → enabled`; a handshake that
//! fails leaves the service faulted ([`Cause::SessionRefused`](crate::supervisor::Cause::SessionRefused))
//! with the ended session's parts ([`Detached`]), taking resets, sets and enables
//! until one succeeds. Off the loop: nothing here runs while a session does.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use hal::DriveBackend;

use crate::command::{CommandPort, Detached, Idle};
use crate::cycle::{Controller, Goal, TrackingStats};
use crate::recorder::RecordSink;
use crate::supervisor::{State, Supervisor};

/// How often the port is polled between sessions.
pub const POLL: Duration = Duration::from_millis(2);

/// The figures of a session that ended with no next one (the summary's).
#[derive(Debug, Clone, Copy)]
pub struct Ended {
    pub stats: TrackingStats,
    /// The supervisor as it stands at the end (after any resets and refused enables).
    pub supervisor: Supervisor,
    pub goal: Goal,
}

/// What became of a session a fault ended.
#[derive(Debug)]
pub enum Reopened<B: DriveBackend> {
    /// The session did not end in a fault, or a stop came before any enable: the
    /// controller as it was.
    Kept(Controller<B>),
    /// A new session, enabled and serving, on the next period.
    Session(Controller<B>),
    /// A stop came after an enable whose handshake failed: no session runs.
    Stopped(Ended),
}

/// The serve loop's state across sessions.
#[derive(Debug)]
pub struct Sessions<'a> {
    port: &'a mut CommandPort,
    stop: &'a AtomicBool,
    estop: &'a AtomicBool,
    period_s: f64,
    opened: u64,
}

impl<'a> Sessions<'a> {
    /// The first session is open; `period_s` is the controller's period.
    pub fn new(
        port: &'a mut CommandPort,
        stop: &'a AtomicBool,
        estop: &'a AtomicBool,
        period_s: f64,
    ) -> Self {
        Self {
            port,
            stop,
            estop,
            period_s,
            opened: 1,
        }
    }

    /// Sessions opened so far (the first included).
    pub fn opened(&self) -> u64 {
        self.opened
    }

    /// The command port, for the next session's loop.
    pub fn port(&mut self) -> &mut CommandPort {
        self.port
    }

    /// After a session's loop has ended and the drive is disabled: if a fault ended
    /// it, waits for a reset and an enable and opens a new session with `connect`
    /// (again after each refused handshake); the recording gets the notes and
    /// transitions meanwhile.
    pub fn after<B: DriveBackend, E: std::fmt::Display>(
        &mut self,
        mut ctl: Controller<B>,
        mut sink: Option<&mut RecordSink>,
        mut connect: impl FnMut() -> Result<Controller<B>, E>,
    ) -> Reopened<B> {
        if ctl.supervisor().state() != State::Faulted {
            return Reopened::Kept(ctl);
        }
        let Some(mut id) = self.wait(&mut ctl, sink.as_deref_mut(), Controller::pop_transition)
        else {
            return Reopened::Kept(ctl);
        };
        // The ended session's ports go first: the new one opens the same.
        let ended_at = ctl.next_session_cycle();
        let ended = Ended {
            stats: *ctl.stats(),
            supervisor: *ctl.supervisor(),
            goal: ctl.goal(),
        };
        let reference = ctl.last_reference();
        drop(ctl);
        let mut detached: Option<Detached> = None;
        loop {
            match connect() {
                Ok(mut c) => {
                    tracing::info!(drive = %c.drive(), "session agreed (enabled)");
                    c.resume_at(ended_at);
                    c.serve();
                    self.opened += 1;
                    self.port.session_started(&mut c, id);
                    return Reopened::Session(c);
                }
                Err(e) => {
                    tracing::warn!(error = %e, "enable: no new session");
                    self.port.session_failed(id, e.to_string());
                    let d = detached.get_or_insert_with(|| {
                        Detached::new(ended.supervisor, ended_at, self.period_s, reference)
                    });
                    d.refused();
                    match self.wait(d, sink.as_deref_mut(), Detached::pop_transition) {
                        Some(next) => id = next,
                        None => {
                            return Reopened::Stopped(Ended {
                                supervisor: *Idle::supervisor(d),
                                ..ended
                            });
                        }
                    }
                }
            }
        }
    }

    /// Polls the port on an idle controller until an enable (its id) or a stop (None).
    fn wait<I: Idle>(
        &mut self,
        idle: &mut I,
        mut sink: Option<&mut RecordSink>,
        pop: impl Fn(&mut I) -> Option<crate::supervisor::Transition>,
    ) -> Option<u64> {
        while !self.stop.load(Ordering::Relaxed) {
            let enable = self.port.between(idle, self.estop.load(Ordering::Relaxed));
            if let Some(s) = sink.as_deref_mut() {
                if let Some(note) = self.port.take_note() {
                    s.push_note(&note);
                }
                while let Some(t) = pop(idle) {
                    s.push_transition(&t);
                }
            }
            if enable.is_some() {
                return enable;
            }
            std::thread::sleep(POLL);
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use std::cell::Cell;

    use hal::{DriveServer, Identity, InProcess, MockDrive, MockSettings};

    use super::*;
    use crate::command::{Command, CommandThreadEnd, Event, channel};
    use crate::supervisor::Cause;

    type Mock = InProcess<MockDrive>;

    fn preset() -> config::Preset {
        let source = config::select(None, "pendulum").expect("embedded preset");
        config::load(&source, &[]).expect("valid preset")
    }

    fn connect(preset: &config::Preset) -> Result<Controller<Mock>, crate::cycle::StartError> {
        let server = DriveServer::new(
            MockDrive::new(MockSettings::default()),
            preset.drive_config(),
            Identity::new("mock", "0"),
            None,
        )
        .expect("mock drive");
        Controller::connect(preset, InProcess::new(server))
    }

    /// A served controller whose session a fault (the e-stop) ended.
    fn faulted(preset: &config::Preset) -> Controller<Mock> {
        let mut ctl = connect(preset).expect("session");
        ctl.serve();
        ctl.conclude(Cause::EmergencyStop);
        ctl.stop().expect("disabling command");
        assert_eq!(ctl.supervisor().state(), State::Faulted);
        ctl
    }

    fn events(end: &mut CommandThreadEnd) -> Vec<String> {
        let mut out = Vec::new();
        while let Ok(e) = end.outbox.pop() {
            out.push(match e {
                Event::Applied { id, .. } => format!("applied {id}"),
                Event::Refusal { id, why } => format!("refusal {id}: {why}"),
                Event::Refused { id, .. } => format!("refused {id}"),
                other => format!("{other:?}"),
            });
        }
        out
    }

    #[test]
    fn a_session_not_ended_by_a_fault_is_kept_without_waiting() {
        let p = preset();
        let (mut port, _end) = channel();
        let (stop, estop) = (AtomicBool::new(false), AtomicBool::new(false));
        let mut s = Sessions::new(&mut port, &stop, &estop, p.controller.period_s);
        let ctl = connect(&p).expect("session");
        let tries = Cell::new(0);
        let r = s.after(ctl, None, || {
            tries.set(tries.get() + 1);
            connect(&p)
        });
        assert!(matches!(r, Reopened::Kept(_)));
        assert_eq!((tries.get(), s.opened()), (0, 1));
    }

    #[test]
    fn reset_then_enable_opens_a_new_enabled_session_on_the_next_period() {
        let p = preset();
        let (mut port, mut end) = channel();
        let (stop, estop) = (AtomicBool::new(false), AtomicBool::new(false));
        let ctl = faulted(&p);
        let next = ctl.next_session_cycle();
        for c in [Command::Reset { id: 1 }, Command::Enable { id: 2 }] {
            end.inbox.push(c).expect("room");
        }
        let mut s = Sessions::new(&mut port, &stop, &estop, p.controller.period_s);
        match s.after(ctl, None, || connect(&p)) {
            Reopened::Session(c) => {
                assert!(c.serving());
                assert_eq!(c.cycles(), next);
                assert_ne!(c.supervisor().state(), State::Faulted);
            }
            other => panic!("no new session: {other:?}"),
        }
        assert_eq!(s.opened(), 2);
        assert_eq!(events(&mut end), ["applied 1", "applied 2"]);
    }

    #[test]
    fn a_refused_handshake_stays_faulted_until_the_next_reset_and_enable() {
        let p = preset();
        let (mut port, mut end) = channel();
        let (stop, estop) = (AtomicBool::new(false), AtomicBool::new(false));
        for id in 1..=4 {
            let c = if id % 2 == 1 {
                Command::Reset { id }
            } else {
                Command::Enable { id }
            };
            end.inbox.push(c).expect("room");
        }
        let tries = Cell::new(0);
        let mut s = Sessions::new(&mut port, &stop, &estop, p.controller.period_s);
        let r = s.after(faulted(&p), None, || {
            tries.set(tries.get() + 1);
            if tries.get() == 1 {
                Err("the drive is gone")
            } else {
                connect(&p).map_err(|_| "no session")
            }
        });
        assert!(matches!(r, Reopened::Session(_)), "{r:?}");
        assert_eq!((tries.get(), s.opened()), (2, 2));
        assert_eq!(
            events(&mut end),
            [
                "applied 1",
                "refusal 2: the drive is gone",
                "applied 3",
                "applied 4"
            ]
        );
    }

    #[test]
    fn a_stop_after_a_refused_handshake_ends_with_the_session_refused() {
        let p = preset();
        let (mut port, mut end) = channel();
        let (stop, estop) = (AtomicBool::new(false), AtomicBool::new(false));
        for c in [Command::Reset { id: 1 }, Command::Enable { id: 2 }] {
            end.inbox.push(c).expect("room");
        }
        let mut s = Sessions::new(&mut port, &stop, &estop, p.controller.period_s);
        let r = s.after(faulted(&p), None, || -> Result<Controller<Mock>, &str> {
            stop.store(true, Ordering::Relaxed);
            Err("the drive is gone")
        });
        match r {
            Reopened::Stopped(ended) => {
                assert_eq!(ended.supervisor.state(), State::Faulted);
                assert_eq!(ended.supervisor.latched(), Some(&Cause::SessionRefused));
            }
            other => panic!("not stopped: {other:?}"),
        }
        assert_eq!(s.opened(), 1);
    }

    #[test]
    fn a_stop_before_any_enable_keeps_the_faulted_controller() {
        let p = preset();
        let (mut port, _end) = channel();
        let (stop, estop) = (AtomicBool::new(true), AtomicBool::new(false));
        let mut s = Sessions::new(&mut port, &stop, &estop, p.controller.period_s);
        match s.after(faulted(&p), None, || connect(&p)) {
            Reopened::Kept(c) => assert_eq!(c.supervisor().state(), State::Faulted),
            other => panic!("not kept: {other:?}"),
        }
    }
}
