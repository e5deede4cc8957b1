//! Goals into a serving controller's loop, and their ends out of it, through bounded
//! lock-free queues (`rtrb`): the command thread builds and checks a plan (allocating,
//! off the loop) and hands it over; the loop installs it at a cycle boundary and hands
//! back the plan it replaced (to be freed off the loop) and what became of each goal.
//! The loop never waits on the command thread.

use crate::cycle::{Controller, CycleRecord, Goal, NotNow};
use crate::envelope::Trip;
use crate::law::Reference;
use crate::plan::Plan;
use crate::recorder::Note;
use crate::supervisor::State;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use hal::DriveBackend;

/// What a serving controller needs of its controller between sessions: the connected
/// one whose session a fault ended, or, after an enable whose handshake failed, the
/// [`Detached`] parts it left.
pub trait Idle {
    fn supervisor(&self) -> &crate::supervisor::Supervisor;
    fn cycles(&self) -> u64;
    fn now_s(&self) -> f64;
    fn last_reference(&self) -> Reference;
    fn reset(&mut self) -> Result<(), crate::supervisor::Refused>;
    fn retune(&mut self, params: &config::ControllerParams);
}

impl<B: DriveBackend> Idle for Controller<B> {
    fn supervisor(&self) -> &crate::supervisor::Supervisor {
        Controller::supervisor(self)
    }
    fn cycles(&self) -> u64 {
        Controller::cycles(self)
    }
    fn now_s(&self) -> f64 {
        Controller::now_s(self)
    }
    fn last_reference(&self) -> Reference {
        Controller::last_reference(self)
    }
    fn reset(&mut self) -> Result<(), crate::supervisor::Refused> {
        Controller::reset(self)
    }
    fn retune(&mut self, params: &config::ControllerParams) {
        Controller::retune(self, params);
    }
}

/// A serving controller with no drive session: an enable's new handshake failed (the
/// drive gone, or refusing). Faulted with [`Cause::SessionRefused`](crate::supervisor::Cause::SessionRefused)
/// until a reset; the next enable tries again. The parameters set meanwhile are kept by
/// the [`CommandPort`] and applied to the next session.
#[derive(Debug, Clone, Copy)]
pub struct Detached {
    supervisor: crate::supervisor::Supervisor,
    cycle: u64,
    period_s: f64,
    reference: Reference,
}

impl Detached {
    /// From the ended session's supervisor, last period and reference.
    pub fn new(
        mut supervisor: crate::supervisor::Supervisor,
        cycle: u64,
        period_s: f64,
        reference: Reference,
    ) -> Self {
        let t = cycle as f64 * period_s;
        supervisor.fault(crate::supervisor::Cause::SessionRefused, cycle, t);
        Self {
            supervisor,
            cycle,
            period_s,
            reference,
        }
    }

    /// Another enable failed: faulted again (after a reset in between) with the same
    /// cause; nothing changes if still faulted.
    pub fn refused(&mut self) {
        let t = self.now_s();
        self.supervisor
            .fault(crate::supervisor::Cause::SessionRefused, self.cycle, t);
    }

    /// The next transition not yet handed to the recorder.
    pub fn pop_transition(&mut self) -> Option<crate::supervisor::Transition> {
        self.supervisor.pop_new()
    }
}

impl Idle for Detached {
    fn supervisor(&self) -> &crate::supervisor::Supervisor {
        &self.supervisor
    }
    fn cycles(&self) -> u64 {
        self.cycle
    }
    fn now_s(&self) -> f64 {
        self.cycle as f64 * self.period_s
    }
    fn last_reference(&self) -> Reference {
        self.reference
    }
    fn reset(&mut self) -> Result<(), crate::supervisor::Refused> {
        let t = self.now_s();
        self.supervisor.reset(self.cycle, t)
    }
    fn retune(&mut self, _: &config::ControllerParams) {}
}

/// A command for the loop, with the command thread's id for it.
// Fixed-size in the queue: boxing the parameters would free on the loop.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum Command {
    /// Follow this plan (preempting a running goal), built from the reference of
    /// period `built_at`.
    Follow {
        id: u64,
        plan: Box<Plan>,
        built_at: u64,
    },
    /// A controlled stop of the motion, then hold.
    Halt { id: u64 },
    /// Follow the setpoints streamed for the client's goal `goal` (preempting a running
    /// goal).
    Stream { id: u64, goal: u64 },
    /// Clear a latched fault, between sessions.
    Reset { id: u64 },
    /// A new session with the drive, between sessions (after a reset).
    Enable { id: u64 },
    /// Parameters set online, from the next cycle on; `note` goes to the recording.
    Retune {
        id: u64,
        params: config::ControllerParams,
        note: Note,
    },
}

/// What became of a command, from the loop.
#[derive(Debug)]
pub enum Event {
    /// The goal runs from this period on.
    Accepted {
        id: u64,
        cycle: u64,
    },
    /// Not taken now (nothing changed).
    Refused {
        id: u64,
        why: NotNow,
    },
    Succeeded {
        id: u64,
        cycle: u64,
    },
    Aborted {
        id: u64,
        trip: Trip,
    },
    /// Replaced by a newer goal, or ended by a halt, at this period.
    Preempted {
        id: u64,
        cycle: u64,
    },
    /// A halt has come to rest; the controller holds.
    Stopped {
        id: u64,
        cycle: u64,
    },
    /// Parameters in effect from this period on (or a reset, an enable, done).
    Applied {
        id: u64,
        cycle: u64,
    },
    /// Refused or failed between sessions, with the reason (off the loop: it may
    /// allocate).
    Refusal {
        id: u64,
        why: String,
    },
    /// A goal open when its session ended (a fault): aborted, with the cause.
    Ended {
        id: u64,
        why: String,
        /// The period the session ended at.
        cycle: u64,
    },
    /// A plan the loop no longer uses: freed by the command thread.
    Done(Box<Plan>),
}

/// What the loop tells the command thread after every cycle: where the reference is
/// (the next plan starts there) and what `status` reports.
#[derive(Debug, Clone, Copy)]
pub struct LoopStatus {
    /// The next period's index.
    pub cycle: u64,
    pub reference: Reference,
    pub state: State,
    /// The latched fault, or the cause of the stop under way.
    pub latched: Option<crate::supervisor::Cause>,
    pub overruns: u64,
    pub wake_latency_ns: i64,
    pub compute_ns: u64,
    pub exchange_ns: u64,
}

/// A plan built from a reference more than this many periods old is refused, unless the
/// reference has not moved since (a hold): the loop would begin it from a state too far
/// from the one it was checked from.
pub const STALE: u64 = 50;

/// The loop's end.
#[derive(Debug)]
pub struct CommandPort {
    inbox: rtrb::Consumer<Command>,
    outbox: rtrb::Producer<Event>,
    reference: rtrb::Producer<LoopStatus>,
    /// A parameter change taken this cycle, for the recording.
    note: Option<Note>,
    /// Setpoints from the setpoint thread, and whether the loop streams (the thread
    /// polls fast only then).
    setpoints: rtrb::Consumer<api::Setpoint>,
    streaming: Arc<AtomicBool>,
    /// The client's goal id of the stream running.
    stream_goal: Option<u64>,
    /// Setpoints taken, and those of the running stream skipped (a newer one came in
    /// the same period, or the client's `seq` jumped).
    pub setpoints_taken: u64,
    pub setpoints_skipped: u64,
    last_setpoint_seq: u64,
    /// The parameters set online last: a new session keeps them.
    params: Option<config::ControllerParams>,
    /// The first period of the session that runs: a plan built before it (from the
    /// reference of an ended session) is stale.
    session_start: u64,
    /// The goal running, and the halt under way.
    goal: Option<u64>,
    halt: Option<u64>,
    /// Events that did not fit in the outbox (the command thread stalled): counted;
    /// a plan among them is leaked rather than freed on the loop.
    pub lost_events: u64,
}

/// The command thread's end.
#[derive(Debug)]
pub struct CommandThreadEnd {
    pub inbox: rtrb::Producer<Command>,
    pub outbox: rtrb::Consumer<Event>,
    /// The loop after its latest cycle (the reference starts the next plan).
    pub reference: rtrb::Consumer<LoopStatus>,
    /// Setpoints for the loop (the setpoint thread's end), and whether it streams.
    pub setpoints: rtrb::Producer<api::Setpoint>,
    pub streaming: Arc<AtomicBool>,
}

/// A connected pair of ends.
pub fn channel() -> (CommandPort, CommandThreadEnd) {
    let (inbox_tx, inbox_rx) = rtrb::RingBuffer::new(16);
    let (outbox_tx, outbox_rx) = rtrb::RingBuffer::new(256);
    let (ref_tx, ref_rx) = rtrb::RingBuffer::new(64);
    let (sp_tx, sp_rx) = rtrb::RingBuffer::new(64);
    let streaming = Arc::new(AtomicBool::new(false));
    (
        CommandPort {
            inbox: inbox_rx,
            outbox: outbox_tx,
            reference: ref_tx,
            note: None,
            setpoints: sp_rx,
            streaming: Arc::clone(&streaming),
            stream_goal: None,
            setpoints_taken: 0,
            setpoints_skipped: 0,
            last_setpoint_seq: 0,
            params: None,
            session_start: 0,
            goal: None,
            halt: None,
            lost_events: 0,
        },
        CommandThreadEnd {
            inbox: inbox_tx,
            outbox: outbox_rx,
            reference: ref_rx,
            setpoints: sp_tx,
            streaming,
        },
    )
}

impl CommandPort {
    fn send(&mut self, e: Event) {
        if let Err(rtrb::PushError::Full(e)) = self.outbox.push(e) {
            self.lost_events += 1;
            if let Event::Done(plan) = e {
                // Never free on the loop: the command thread has stopped taking events.
                std::mem::forget(plan);
            }
        }
    }

    /// Before a cycle: takes at most one command, then the newest setpoint of a stream.
    pub fn before<B: DriveBackend>(&mut self, ctl: &mut Controller<B>) {
        if let Ok(command) = self.inbox.pop() {
            self.take(ctl, command);
        }
        let streaming = ctl.streaming();
        let mut newest = None;
        while let Ok(sp) = self.setpoints.pop() {
            if streaming && Some(sp.goal) == self.stream_goal {
                if sp.seq <= self.last_setpoint_seq {
                    // Out of order: an older setpoint than one taken.
                    self.setpoints_skipped += 1;
                    continue;
                }
                if newest.is_some() || sp.seq > self.last_setpoint_seq + 1 {
                    self.setpoints_skipped += 1;
                }
                self.last_setpoint_seq = sp.seq;
                newest = Some(sp);
            }
        }
        if let Some(sp) = newest {
            self.setpoints_taken += 1;
            // A bad setpoint aborts the stream (the goal's end reports why).
            let _ = ctl.setpoint(&sp);
        }
        if self.streaming.load(Ordering::Relaxed) != ctl.streaming() {
            self.streaming.store(ctl.streaming(), Ordering::Relaxed);
        }
    }

    fn take<B: DriveBackend>(&mut self, ctl: &mut Controller<B>, command: Command) {
        let cycle = ctl.cycles();
        match command {
            // Stale: built more than STALE periods ago from a reference that has moved
            // since (the loop would begin it from a state too far from the one it was
            // checked from; a hold's reference does not move). A plan built in an
            // earlier session is stale too.
            Command::Follow { id, plan, built_at }
                if built_at > cycle
                    || built_at < self.session_start
                    || (cycle.saturating_sub(built_at) > STALE
                        && !ctl.continues_from(plan.start())) =>
            {
                self.send(Event::Refused {
                    id,
                    why: NotNow::Stale,
                });
                self.send(Event::Done(plan));
            }
            Command::Follow { id, plan, .. } => match ctl.install(plan) {
                Ok((old, preempted)) => {
                    if let (true, Some(prev)) = (preempted, self.goal) {
                        self.send(Event::Preempted { id: prev, cycle });
                    }
                    self.goal = Some(id);
                    self.send(Event::Accepted { id, cycle });
                    if let Some(old) = old {
                        self.send(Event::Done(old));
                    }
                }
                Err((plan, why)) => {
                    self.send(Event::Refused { id, why });
                    self.send(Event::Done(plan));
                }
            },
            Command::Halt { id } => match ctl.halt() {
                Ok(running) => {
                    if let (true, Some(prev)) = (running, self.goal.take()) {
                        self.send(Event::Preempted { id: prev, cycle });
                    }
                    self.halt = Some(id);
                    self.send(Event::Accepted { id, cycle });
                }
                Err(why) => self.send(Event::Refused { id, why }),
            },
            Command::Stream { id, goal } => match ctl.stream() {
                Ok(preempted) => {
                    if let (true, Some(prev)) = (preempted, self.goal) {
                        self.send(Event::Preempted { id: prev, cycle });
                    }
                    self.goal = Some(id);
                    self.stream_goal = Some(goal);
                    self.last_setpoint_seq = 0;
                    self.send(Event::Accepted { id, cycle });
                }
                Err(why) => self.send(Event::Refused { id, why }),
            },
            Command::Reset { id } | Command::Enable { id } => self.send(Event::Refused {
                id,
                why: NotNow::Commanding,
            }),
            Command::Retune { id, params, note } => {
                self.params = Some(params);
                ctl.retune(&params);
                self.note = Some(Note {
                    cycle,
                    t_s: ctl.now_s(),
                    ..note
                });
                self.send(Event::Applied { id, cycle });
            }
        }
    }

    /// Between sessions (a fault has ended one; no loop runs): reports the controller's
    /// state, ends the goals still open with the cause, and takes one command (polled by
    /// the caller). Returns the id of an enable to carry out: the caller opens a new
    /// session and then calls [`session_started`](Self::session_started). Off the loop.
    pub fn between(&mut self, ctl: &mut impl Idle, estop: bool) -> Option<u64> {
        let why = || match ctl.supervisor().latched() {
            Some(c) => format!("the session ended: {c}"),
            None => "the session ended".to_owned(),
        };
        for id in [self.goal.take(), self.halt.take()].into_iter().flatten() {
            self.send(Event::Ended {
                id,
                why: why(),
                cycle: ctl.cycles(),
            });
        }
        self.streaming.store(false, Ordering::Relaxed);
        let _ = self.reference.push(LoopStatus {
            cycle: ctl.cycles(),
            reference: ctl.last_reference(),
            state: ctl.supervisor().state(),
            latched: ctl.supervisor().latched().copied(),
            overruns: 0,
            wake_latency_ns: 0,
            compute_ns: 0,
            exchange_ns: 0,
        });
        let command = self.inbox.pop().ok()?;
        let state = ctl.supervisor().state();
        match command {
            Command::Reset { id } | Command::Enable { id } if estop => {
                self.send(Event::Refused {
                    id,
                    why: NotNow::EmergencyStop,
                });
            }
            Command::Reset { id }
                if matches!(
                    ctl.supervisor().latched(),
                    Some(crate::supervisor::Cause::RecordingFailed)
                ) =>
            {
                self.send(Event::Refused {
                    id,
                    why: NotNow::RecordingFailed,
                });
            }
            Command::Reset { id } => match ctl.reset() {
                Ok(()) => self.send(Event::Applied {
                    id,
                    cycle: ctl.cycles(),
                }),
                Err(_) => self.send(Event::Refused {
                    id,
                    why: NotNow::NotFaulted(state),
                }),
            },
            Command::Enable { id } if state == State::Disabled => return Some(id),
            Command::Enable { id } => self.send(Event::Refused {
                id,
                why: NotNow::NotDisabled(state),
            }),
            Command::Retune { id, params, note } => {
                self.params = Some(params);
                ctl.retune(&params);
                self.note = Some(Note {
                    cycle: ctl.cycles(),
                    t_s: ctl.now_s(),
                    ..note
                });
                self.send(Event::Applied {
                    id,
                    cycle: ctl.cycles(),
                });
            }
            Command::Follow { id, plan, .. } => {
                self.send(Event::Refused {
                    id,
                    why: NotNow::NotCommanding(state),
                });
                self.send(Event::Done(plan));
            }
            Command::Halt { id } | Command::Stream { id, .. } => self.send(Event::Refused {
                id,
                why: NotNow::NotCommanding(state),
            }),
        }
        None
    }

    /// A new session runs (after an enable): the parameters set online carry over, and
    /// the enable is answered.
    pub fn session_started<B: DriveBackend>(&mut self, ctl: &mut Controller<B>, enable: u64) {
        self.session_start = ctl.cycles();
        if let Some(p) = &self.params {
            ctl.retune(p);
        }
        self.send(Event::Applied {
            id: enable,
            cycle: ctl.cycles(),
        });
    }

    /// An enable that failed (the drive gone): answered with why.
    pub fn session_failed(&mut self, enable: u64, why: String) {
        self.send(Event::Refusal { id: enable, why });
    }

    /// The parameter change taken before this cycle, once: for the recording.
    pub fn take_note(&mut self) -> Option<Note> {
        self.note.take()
    }

    /// After a cycle: the goal's end, a halt at rest, and the reference for the next
    /// plan's start.
    pub fn after<B: DriveBackend>(
        &mut self,
        ctl: &Controller<B>,
        record: &CycleRecord,
        overruns: u64,
    ) {
        let reference = ctl.last_reference();
        if let Some(id) = self.goal {
            match ctl.goal() {
                Goal::Succeeded { cycle } => {
                    self.goal = None;
                    self.send(Event::Succeeded { id, cycle });
                }
                Goal::Aborted(trip) => {
                    self.goal = None;
                    self.send(Event::Aborted { id, trip });
                }
                _ => {}
            }
        }
        if let Some(id) = self.halt
            && ctl.supervisor().state() == State::Enabled
        {
            self.halt = None;
            self.send(Event::Stopped {
                id,
                cycle: ctl.cycles().saturating_sub(1),
            });
        }
        let _ = self.reference.push(LoopStatus {
            cycle: ctl.cycles(),
            reference,
            state: ctl.supervisor().state(),
            latched: ctl.supervisor().latched().copied(),
            overruns,
            wake_latency_ns: record.timing.wake_latency_ns,
            compute_ns: record.timing.compute_ns,
            exchange_ns: record.timing.exchange_ns,
        });
    }
}
