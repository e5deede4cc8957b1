//! The serving controller's command thread: takes goals from the command service and
//! parameter requests from the parameter service (`api::ipc::command`), builds and
//! checks each plan and each parameter set off the loop, hands them to the loop through
//! the [`crate::command`] queues, and answers each client with what became of its
//! request. Never on the loop's thread; the loop never waits on it.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use api::ipc::Services as _;
use api::ipc::command::{ActiveGoal, CommandServer, ParamServer, respond};
use api::{GoalRequest, GoalResponse, ParamRequest, ParamResponse};
use config::AxisEnvelope;
use config::tunable::Tunable;
use hal::MAX_AXES;
use hal::ipc::{IpcConfig, IpcError};

use crate::command::{Command, CommandThreadEnd, Event, LoopStatus};
use crate::parts::{Assembly, Offer, PARTS_TIMEOUT};
use crate::plan::{Plan, Waypoint};
use crate::recorder::Note;

/// What the thread needs to check a plan.
#[derive(Debug, Clone)]
pub struct Limits {
    pub envelope: [AxisEnvelope; MAX_AXES],
    pub axes: usize,
    pub period_s: f64,
    pub names: Vec<String>,
}

impl Limits {
    pub fn of(preset: &config::Preset) -> Self {
        let axes = preset.axes();
        let mut envelope = [AxisEnvelope::OPEN; MAX_AXES];
        envelope[..axes].copy_from_slice(&preset.controller.envelope[..axes]);
        Self {
            envelope,
            axes,
            period_s: preset.controller.period_s,
            names: (0..axes)
                .map(|i| preset.drive.axis[i].name().to_owned())
                .collect(),
        }
    }
}

/// What `status` reports beside the loop's own state.
#[derive(Debug, Clone)]
pub struct Serving {
    /// The drive's identity from the handshake.
    pub drive: String,
    pub started: Instant,
}

/// The running command thread; stopped when dropped.
#[derive(Debug)]
pub struct CommandThread {
    quit: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
    setpoints: Option<JoinHandle<()>>,
}

impl Drop for CommandThread {
    fn drop(&mut self) {
        self.quit.store(true, Ordering::Relaxed);
        for h in [self.handle.take(), self.setpoints.take()]
            .into_iter()
            .flatten()
        {
            let _ = h.join();
        }
    }
}

/// How often the setpoint thread looks for setpoints while the loop streams, and while
/// it does not.
const SETPOINT_POLL: Duration = Duration::from_micros(200);
const SETPOINT_IDLE: Duration = Duration::from_millis(5);

/// The setpoint thread: hands every setpoint that comes to the loop's queue.
fn setpoint_thread(
    config: IpcConfig,
    mut queue: rtrb::Producer<api::Setpoint>,
    streaming: Arc<AtomicBool>,
    quit: Arc<AtomicBool>,
    opened: std::sync::mpsc::Sender<Result<(), IpcError>>,
) {
    let subscriber = match api::ipc::setpoint::SetpointSubscriber::open(&config) {
        Ok(s) => {
            let _ = opened.send(Ok(()));
            s
        }
        Err(e) => {
            let _ = opened.send(Err(e));
            return;
        }
    };
    while !quit.load(Ordering::Relaxed) {
        while let Ok(Some(sp)) = subscriber.try_next() {
            // Full: the loop has stopped taking them; the newest are dropped.
            let _ = queue.push(sp);
        }
        std::thread::sleep(if streaming.load(Ordering::Relaxed) {
            SETPOINT_POLL
        } else {
            SETPOINT_IDLE
        });
    }
}

/// The waypoints of a FOLLOW request, or why they are refused.
pub fn waypoints(request: &GoalRequest, axes: usize) -> Result<Vec<Waypoint>, String> {
    if request.axes as usize != axes {
        return Err(format!(
            "the goal gives {} joints, this controller has {axes}",
            request.axes
        ));
    }
    let n = request.count as usize;
    if n == 0 || n > request.waypoints.len() {
        return Err(format!(
            "count = {}: must be 1 to {}",
            request.count,
            request.waypoints.len()
        ));
    }
    Ok(request.waypoints[..n]
        .iter()
        .map(|w| {
            let mut pos = [0.0; MAX_AXES];
            pos[..axes].copy_from_slice(&w.pos[..axes]);
            Waypoint {
                t_s: w.t_s,
                pos,
                vel: (w.has & 1 != 0).then_some(w.vel),
                acc: (w.has & 2 != 0).then_some(w.acc),
            }
        })
        .collect())
}

/// The `status` answer: a JSON object.
fn status_json(
    tunable: &Tunable,
    serving: &Serving,
    latest: Option<&LoopStatus>,
    goals: &HashMap<u64, (ActiveGoal, u64)>,
) -> String {
    let p = tunable.preset();
    let mut v = serde_json::json!({
        "preset": p.name(),
        "source": tunable.label(),
        "digest": tunable.digest(),
        "sets": tunable.sets(),
        "law": p.controller.law.name(),
        "drive": serving.drive,
        "uptime_s": serving.started.elapsed().as_secs_f64(),
        "goals_open": goals.len(),
        // The joints a goal gives, in order: a client learns them here without a
        // monitor of the state stream (whose places a watcher may hold).
        "joints": (0..p.axes()).map(|i| p.drive.axis[i].name()).collect::<Vec<_>>(),
    });
    match latest {
        Some(l) => {
            v["state"] = l.state.name().into();
            v["cycle"] = l.cycle.into();
            v["t_s"] = (l.cycle as f64 * p.controller.period_s).into();
            v["overruns"] = l.overruns.into();
            v["timing_ns"] = serde_json::json!({
                "wake_latency": l.wake_latency_ns, "compute": l.compute_ns,
                "exchange": l.exchange_ns
            });
            v["latched"] = match &l.latched {
                Some(c) => c.to_string().into(),
                None => serde_json::Value::Null,
            };
        }
        None => v["state"] = "starting".into(),
    }
    v.to_string()
}

/// The command thread's part of the [`CommandThreadEnd`].
struct ThreadEnd {
    inbox: rtrb::Producer<Command>,
    outbox: rtrb::Consumer<Event>,
    reference: rtrb::Consumer<LoopStatus>,
}

/// The thread's state between polls.
struct Worker {
    server: CommandServer,
    params: ParamServer,
    end: ThreadEnd,
    tunable: Tunable,
    serving: Serving,
    next_id: u64,
    /// id → (the request being answered, the client's goal id)
    open: HashMap<u64, (ActiveGoal, u64)>,
    /// (client, goal) → the parts of a trajectory so far, and the goals dropped.
    parts: Assembly<(String, u64)>,
    /// id → (a set, reset or enable awaiting the loop, the text of its answer)
    sets: HashMap<u64, (api::ipc::command::Active<ParamRequest>, String)>,
    latest: Option<LoopStatus>,
}

impl Worker {
    fn drain_status(&mut self) {
        while let Ok(r) = self.end.reference.pop() {
            self.latest = Some(r);
        }
    }

    fn goals(&mut self, quitting: bool) {
        // A part-trajectory whose client went quiet is aborted (and remembered).
        for (_, why) in self.parts.expire(Instant::now(), |k| k.1) {
            tracing::warn!("{why}");
        }
        while let Ok(Some(request)) = self.server.receive() {
            // The newest reference, for this request's plan.
            self.drain_status();
            self.next_id += 1;
            let id = self.next_id;
            let goal = request.payload().goal;
            let refuse = |why: &str| {
                let _ = respond(
                    &request,
                    &GoalResponse::new(goal, GoalResponse::REFUSED, 0, why),
                );
            };
            if quitting {
                refuse("the controller is stopping");
                continue;
            }
            let limits = Limits::of(self.tunable.preset());
            match request.payload().kind {
                GoalRequest::FOLLOW => {
                    let part_waypoints = match waypoints(request.payload(), limits.axes) {
                        Ok(w) => w,
                        Err(why) => {
                            refuse(&why);
                            continue;
                        }
                    };
                    let key = (format!("{:?}", request.origin()), goal);
                    let (part, parts) = (request.payload().part, request.payload().parts);
                    let all = match self.parts.offer(
                        key,
                        goal,
                        part,
                        parts,
                        part_waypoints,
                        Instant::now(),
                    ) {
                        Offer::Complete(all) => all,
                        Offer::Part(n) => {
                            let so_far = format!("{n} waypoints so far");
                            let r = GoalResponse::new(goal, GoalResponse::PART, 0, &so_far);
                            let _ = respond(&request, &r);
                            continue;
                        }
                        Offer::Aborted(why) => {
                            tracing::warn!("{why}");
                            let r = GoalResponse::new(goal, GoalResponse::ABORTED, 0, &why);
                            let _ = respond(&request, &r);
                            continue;
                        }
                        Offer::Refused(why) => {
                            refuse(&why);
                            continue;
                        }
                    };
                    let Some(status) = self.latest else {
                        refuse("the controller has not started its loop yet");
                        continue;
                    };
                    let names: Vec<&str> = limits.names.iter().map(String::as_str).collect();
                    let plan = Plan::new(&status.reference, &all, limits.axes)
                        .map_err(|e| e.0)
                        .and_then(|p| {
                            p.check(&limits.envelope, limits.period_s, &names)
                                .map_err(|e| e.0)
                                .map(|()| p)
                        });
                    match plan {
                        Err(why) => refuse(&why),
                        Ok(plan) => {
                            let command = Command::Follow {
                                id,
                                plan: Box::new(plan),
                                built_at: status.cycle,
                            };
                            if self.end.inbox.push(command).is_err() {
                                refuse("the controller is busy: try again");
                                continue;
                            }
                            self.open.insert(id, (request, goal));
                        }
                    }
                }
                GoalRequest::STREAM => {
                    if request.payload().axes as usize != limits.axes {
                        refuse(&format!(
                            "the stream gives {} joints, this controller has {}",
                            request.payload().axes,
                            limits.axes
                        ));
                        continue;
                    }
                    if self.end.inbox.push(Command::Stream { id, goal }).is_err() {
                        refuse("the controller is busy: try again");
                        continue;
                    }
                    self.open.insert(id, (request, goal));
                }
                GoalRequest::STOP => {
                    if self.end.inbox.push(Command::Halt { id }).is_err() {
                        refuse("the controller is busy: try again");
                        continue;
                    }
                    self.open.insert(id, (request, goal));
                }
                k => refuse(&format!(
                    "kind = {k}: must be 1 (follow), 2 (stop) or 3 (stream)"
                )),
            }
        }
    }

    fn param_requests(&mut self, quitting: bool) {
        while let Ok(Some(request)) = self.params.receive() {
            self.drain_status();
            let q = *request.payload();
            let cycle = self.latest.map_or(0, |l| l.cycle);
            let answer = |result: u32, cycle: u64, text: &str| {
                let _ = respond(&request, &ParamResponse::new(q.id, result, cycle, text));
            };
            match q.op {
                ParamRequest::GET => match self.tunable.get(q.arg()) {
                    Ok(v) => answer(ParamResponse::OK, cycle, &v),
                    Err(e) => answer(ParamResponse::REFUSED, cycle, &e.to_string()),
                },
                ParamRequest::STATUS => answer(
                    ParamResponse::OK,
                    cycle,
                    &status_json(
                        &self.tunable,
                        &self.serving,
                        self.latest.as_ref(),
                        &self.open,
                    ),
                ),
                ParamRequest::SET if quitting => {
                    answer(ParamResponse::REFUSED, cycle, "the controller is stopping");
                }
                ParamRequest::SET => {
                    let arg = q.arg().trim().to_owned();
                    let was = arg
                        .split_once('=')
                        .and_then(|(k, _)| self.tunable.get(k).ok())
                        .unwrap_or_else(|| "unset".into());
                    let mut next = Box::new(self.tunable.clone());
                    let params = match next.set(&arg) {
                        Ok(p) => p.controller,
                        Err(e) => {
                            answer(ParamResponse::REFUSED, cycle, &e.to_string());
                            continue;
                        }
                    };
                    self.next_id += 1;
                    let id = self.next_id;
                    let note = Note::new(&format!("{arg} (was {was})"));
                    if self
                        .end
                        .inbox
                        .push(Command::Retune { id, params, note })
                        .is_err()
                    {
                        answer(
                            ParamResponse::REFUSED,
                            cycle,
                            "the controller is busy: try again",
                        );
                        continue;
                    }
                    // Taken now: the next set builds on it (the loop applies them in order).
                    self.tunable = *next;
                    self.sets.insert(id, (request, arg));
                }
                ParamRequest::RESET | ParamRequest::ENABLE if quitting => {
                    answer(ParamResponse::REFUSED, cycle, "the controller is stopping");
                }
                ParamRequest::RESET | ParamRequest::ENABLE => {
                    self.next_id += 1;
                    let id = self.next_id;
                    let (command, done) = if q.op == ParamRequest::RESET {
                        (Command::Reset { id }, "reset: disabled")
                    } else {
                        (Command::Enable { id }, "enabled: a new session, holding")
                    };
                    if self.end.inbox.push(command).is_err() {
                        answer(
                            ParamResponse::REFUSED,
                            cycle,
                            "the controller is busy: try again",
                        );
                        continue;
                    }
                    self.sets.insert(id, (request, done.to_owned()));
                }
                op => answer(
                    ParamResponse::REFUSED,
                    cycle,
                    &format!(
                        "op = {op}: must be 1 (get), 2 (set), 3 (status), 4 (reset) or 5 (enable)"
                    ),
                ),
            }
        }
    }

    fn events(&mut self) {
        while let Ok(event) = self.end.outbox.pop() {
            let (id, result, cycle, reason) = match event {
                Event::Done(plan) => {
                    drop(plan);
                    continue;
                }
                Event::Refused { id, why } if self.sets.contains_key(&id) => {
                    self.answer_param(id, ParamResponse::REFUSED, 0, &why.to_string());
                    continue;
                }
                Event::Refusal { id, why } if self.sets.contains_key(&id) => {
                    self.answer_param(id, ParamResponse::REFUSED, 0, &why);
                    continue;
                }
                Event::Applied { id, cycle } => {
                    self.answer_param(id, ParamResponse::OK, cycle, "");
                    continue;
                }
                Event::Refusal { id, why } => (id, GoalResponse::REFUSED, 0, why),
                Event::Ended { id, why, cycle } => (id, GoalResponse::ABORTED, cycle, why),
                Event::Accepted { id, cycle } => (id, GoalResponse::ACCEPTED, cycle, String::new()),
                Event::Refused { id, why } => (id, GoalResponse::REFUSED, 0, why.to_string()),
                Event::Succeeded { id, cycle } => {
                    (id, GoalResponse::SUCCEEDED, cycle, String::new())
                }
                Event::Aborted { id, trip } => {
                    (id, GoalResponse::ABORTED, trip.cycle, trip.to_string())
                }
                Event::Preempted { id, cycle } => {
                    (id, GoalResponse::PREEMPTED, cycle, String::new())
                }
                Event::Stopped { id, cycle } => (id, GoalResponse::STOPPED, cycle, String::new()),
            };
            let response = GoalResponse::new(0, result, cycle, &reason);
            if let Some((request, goal)) = self.open.get(&id) {
                let _ = respond(
                    request,
                    &GoalResponse {
                        goal: *goal,
                        ..response
                    },
                );
            }
            if response.is_final() {
                self.open.remove(&id);
            }
        }
    }

    /// Answers the parameter request `id` (its own text when `text` is empty).
    fn answer_param(&mut self, id: u64, result: u32, cycle: u64, text: &str) {
        if let Some((request, done)) = self.sets.remove(&id) {
            let q = request.payload();
            let text = if text.is_empty() { &done } else { text };
            let _ = respond(&request, &ParamResponse::new(q.id, result, cycle, text));
        }
    }

    /// The loop has ended (a fault, Ctrl-C, the e-stop): every request still open
    /// learns it, none is left waiting.
    fn quit(&mut self) {
        const WHY: &str = "the controller stopped serving (see its log and summary)";
        for (_, (request, goal)) in self.open.drain() {
            let _ = respond(
                &request,
                &GoalResponse::new(goal, GoalResponse::ABORTED, 0, WHY),
            );
        }
        for (_, (request, _)) in self.sets.drain() {
            let q = request.payload();
            let _ = respond(
                &request,
                &ParamResponse::new(q.id, ParamResponse::REFUSED, 0, WHY),
            );
        }
    }
}

impl CommandThread {
    /// Opens the command and parameter services (refused if another controller serves
    /// them) and starts the thread. `tunable`: the preset the loop runs.
    pub fn start(
        config: &IpcConfig,
        end: CommandThreadEnd,
        tunable: Tunable,
        serving: Serving,
    ) -> Result<Self, IpcError> {
        let quit = Arc::new(AtomicBool::new(false));
        let quit_flag = Arc::clone(&quit);
        let (opened_tx, opened_rx) = std::sync::mpsc::channel();
        let thread_config = config.clone();
        let CommandThreadEnd {
            inbox,
            outbox,
            reference,
            setpoints,
            streaming,
        } = end;
        let (sp_opened_tx, sp_opened_rx) = std::sync::mpsc::channel();
        let (sp_config, sp_quit) = (config.clone(), Arc::clone(&quit));
        let setpoints = std::thread::Builder::new()
            .name("setpoints".into())
            .spawn(move || setpoint_thread(sp_config, setpoints, streaming, sp_quit, sp_opened_tx))
            .map_err(|e| IpcError::Service {
                service: config.setpoint_service(),
                reason: format!("cannot start the setpoint thread: {e}"),
            })?;
        let end = ThreadEnd {
            inbox,
            outbox,
            reference,
        };
        let handle = std::thread::Builder::new()
            .name("commands".into())
            .spawn(move || {
                // iceoryx2's ports stay on the thread that made them.
                let opened = CommandServer::open(&thread_config)
                    .and_then(|s| ParamServer::open(&thread_config).map(|p| (s, p)));
                let (server, params) = match opened {
                    Ok(s) => {
                        let _ = opened_tx.send(Ok(()));
                        s
                    }
                    Err(e) => {
                        let _ = opened_tx.send(Err(e));
                        return;
                    }
                };
                let mut w = Worker {
                    server,
                    params,
                    end,
                    tunable,
                    serving,
                    next_id: 0,
                    open: HashMap::new(),
                    parts: Assembly::new(4 * api::ipc::command::MAX_CLIENTS, PARTS_TIMEOUT),
                    sets: HashMap::new(),
                    latest: None,
                };
                loop {
                    let quitting = quit_flag.load(Ordering::Relaxed);
                    // Kept drained: the loop's newest status must find room.
                    w.drain_status();
                    w.goals(quitting);
                    w.param_requests(quitting);
                    w.events();
                    if quitting {
                        w.quit();
                        return;
                    }
                    std::thread::sleep(Duration::from_millis(2));
                }
            })
            .map_err(|e| IpcError::Service {
                service: config.command_service_name(),
                reason: format!("cannot start the command thread: {e}"),
            })?;
        let opened = opened_rx.recv().unwrap_or_else(|_| {
            Err(IpcError::Service {
                service: config.command_service_name(),
                reason: "the command thread ended at start".into(),
            })
        });
        let sp_opened = sp_opened_rx.recv().unwrap_or_else(|_| {
            Err(IpcError::Service {
                service: config.setpoint_service(),
                reason: "the setpoint thread ended at start".into(),
            })
        });
        let thread = Self {
            quit,
            handle: Some(handle),
            setpoints: Some(setpoints),
        };
        opened.and(sp_opened).map(|()| thread)
    }
}
