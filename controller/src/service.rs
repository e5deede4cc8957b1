//! The serving controller's command thread: takes goals from the command service
//! (`hal::ipc::command`), builds and checks each plan off the loop, hands it to the
//! loop through the [`crate::command`] queues, and answers each client with what
//! became of its goal. Never on the loop's thread; the loop never waits on it.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use config::AxisEnvelope;
use hal::ipc::command::{ActiveGoal, CommandServer, respond};
use hal::ipc::{IpcConfig, IpcError};
use hal::{GoalRequest, GoalResponse, MAX_AXES};

use crate::command::{Command, CommandThreadEnd, Event};
use crate::law::Reference;
use crate::plan::{Plan, Waypoint};

/// What the thread needs to check a plan.
#[derive(Debug, Clone)]
pub struct Limits {
    pub envelope: [AxisEnvelope; MAX_AXES],
    pub axes: usize,
    pub period_s: f64,
    pub names: Vec<String>,
}

/// The running command thread; stopped when dropped.
#[derive(Debug)]
pub struct CommandThread {
    quit: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
}

impl Drop for CommandThread {
    fn drop(&mut self) {
        self.quit.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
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

impl CommandThread {
    /// Opens the command service (refused if another controller serves it) and starts
    /// the thread.
    pub fn start(
        config: &IpcConfig,
        mut end: CommandThreadEnd,
        limits: Limits,
    ) -> Result<Self, IpcError> {
        let quit = Arc::new(AtomicBool::new(false));
        let quit_flag = Arc::clone(&quit);
        let (opened_tx, opened_rx) = std::sync::mpsc::channel();
        let thread_config = config.clone();
        let handle = std::thread::Builder::new()
            .name("commands".into())
            .spawn(move || {
                // iceoryx2's ports stay on the thread that made them.
                let server = match CommandServer::open(&thread_config) {
                    Ok(s) => {
                        let _ = opened_tx.send(Ok(()));
                        s
                    }
                    Err(e) => {
                        let _ = opened_tx.send(Err(e));
                        return;
                    }
                };
                let mut next_id = 0u64;
                // id → (the request being answered, the client's goal id)
                let mut open: HashMap<u64, (ActiveGoal, u64)> = HashMap::new();
                let mut latest: Option<(u64, Reference)> = None;
                let names: Vec<&str> = limits.names.iter().map(String::as_str).collect();
                loop {
                    let quitting = quit_flag.load(Ordering::Relaxed);
                    // Kept drained: the loop's newest reference must find room.
                    while let Ok(r) = end.reference.pop() {
                        latest = Some(r);
                    }
                    while let Ok(Some(request)) = server.receive() {
                        // The newest reference, for this request's plan.
                        while let Ok(r) = end.reference.pop() {
                            latest = Some(r);
                        }
                        next_id += 1;
                        let id = next_id;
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
                        match request.payload().kind {
                            GoalRequest::FOLLOW => {
                                let Some((built_at, start)) = latest else {
                                    refuse("the controller has not started its loop yet");
                                    continue;
                                };
                                let plan = waypoints(request.payload(), limits.axes)
                                    .and_then(|w| {
                                        Plan::new(&start, &w, limits.axes).map_err(|e| e.0)
                                    })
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
                                            built_at,
                                        };
                                        if end.inbox.push(command).is_err() {
                                            refuse("the controller is busy: try again");
                                            continue;
                                        }
                                        open.insert(id, (request, goal));
                                    }
                                }
                            }
                            GoalRequest::STOP => {
                                if end.inbox.push(Command::Halt { id }).is_err() {
                                    refuse("the controller is busy: try again");
                                    continue;
                                }
                                open.insert(id, (request, goal));
                            }
                            k => refuse(&format!("kind = {k}: must be 1 (follow) or 2 (stop)")),
                        }
                    }
                    while let Ok(event) = end.outbox.pop() {
                        let (id, result, cycle, reason) = match event {
                            Event::Done(plan) => {
                                drop(plan);
                                continue;
                            }
                            Event::Accepted { id, cycle } => {
                                (id, GoalResponse::ACCEPTED, cycle, String::new())
                            }
                            Event::Refused { id, why } => {
                                (id, GoalResponse::REFUSED, 0, why.to_string())
                            }
                            Event::Succeeded { id, cycle } => {
                                (id, GoalResponse::SUCCEEDED, cycle, String::new())
                            }
                            Event::Aborted { id, trip } => {
                                (id, GoalResponse::ABORTED, trip.cycle, trip.to_string())
                            }
                            Event::Preempted { id, cycle } => {
                                (id, GoalResponse::PREEMPTED, cycle, String::new())
                            }
                            Event::Stopped { id, cycle } => {
                                (id, GoalResponse::STOPPED, cycle, String::new())
                            }
                        };
                        let response = GoalResponse::new(0, result, cycle, &reason);
                        if let Some((request, goal)) = open.get(&id) {
                            let _ = respond(
                                request,
                                &GoalResponse {
                                    goal: *goal,
                                    ..response
                                },
                            );
                        }
                        if response.is_final() {
                            open.remove(&id);
                        }
                    }
                    if quitting {
                        // The loop has ended (a fault, Ctrl-C, the e-stop): every goal
                        // still open learns it, none is left waiting.
                        for (_, (request, goal)) in open.drain() {
                            let _ = respond(
                                &request,
                                &GoalResponse::new(
                                    goal,
                                    GoalResponse::ABORTED,
                                    0,
                                    "the controller stopped serving (see its log and summary)",
                                ),
                            );
                        }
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
        let thread = Self {
            quit,
            handle: Some(handle),
        };
        opened.map(|()| thread)
    }
}
