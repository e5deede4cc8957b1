//! The control-loop thread: the backend opened and the session agreed on it (iceoryx2's
//! ports are not `Send`), the service started, a trajectory installed, real-time set-up
//! handed back as a preflight, then the loop, session after session while serving
//! ([`controller::serve::Sessions`]).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use config::Preset;
use config::runtime::BackendKind;
use controller::cycle::{Controller, TrackingStats};
use controller::progress::{Progress, Tee};
use controller::recorder::RecordSink;
use controller::rt::{self, RtSettings};
use controller::runtime::{self, Ending, Pacing};
use controller::serve::{Reopened, Sessions};
use controller::timing::TimingStats;

use crate::AppError;
use crate::app::backend::open_backend;
use crate::app::child::PlantChild;

/// What the loop thread is given.
#[derive(Debug)]
pub(crate) struct Job {
    pub preset: Preset,
    pub tunable: config::tunable::Tunable,
    pub serve: bool,
    pub cycles: u64,
    pub pacing: Pacing,
    pub rt_settings: Option<RtSettings>,
    pub startup_timeout: Duration,
    pub waypoints: Option<(std::path::PathBuf, Vec<controller::plan::Waypoint>)>,
    pub child: Option<Arc<std::sync::Mutex<std::process::Child>>>,
    pub stop: Arc<AtomicBool>,
    pub estop: Arc<AtomicBool>,
    pub progress: Arc<Progress>,
    pub epoch_ns: Arc<AtomicU64>,
    pub sink: Option<RecordSink>,
    pub preflight: std::sync::mpsc::Sender<Result<rt::Preflight, rt::RtError>>,
}

/// What the loop thread hands back.
#[derive(Debug)]
pub(crate) struct LoopResult {
    pub stats: TrackingStats,
    pub sink: Option<RecordSink>,
    pub timing: TimingStats,
    pub ending: Ending,
    pub stop_error: Option<hal::HalError>,
    pub supervisor: controller::supervisor::Supervisor,
    pub goal: controller::cycle::Goal,
    pub service: Option<serde_json::Value>,
}

/// The summary's `service` section.
#[cfg_attr(not(feature = "iceoryx2"), allow(unused_variables))]
fn service_summary(
    #[cfg(feature = "iceoryx2")] stream: Option<&controller::stream::StateStream>,
    port: Option<&controller::command::CommandPort>,
    sessions: u64,
) -> Option<serde_json::Value> {
    let mut service = serde_json::Map::new();
    #[cfg(feature = "iceoryx2")]
    if let Some(s) = stream {
        let (dropped, failed) = s.losses();
        service.insert(
            "state_stream".into(),
            serde_json::json!({"samples": s.published(), "dropped": dropped,
                "send_failed": failed}),
        );
    }
    if let Some(p) = port {
        service.insert("sessions".into(), sessions.into());
        service.insert(
            "commands".into(),
            serde_json::json!({"lost_events": p.lost_events,
                "setpoints_taken": p.setpoints_taken,
                "setpoints_skipped": p.setpoints_skipped}),
        );
    }
    (!service.is_empty()).then_some(serde_json::Value::Object(service))
}

/// The loop thread's body.
pub(crate) fn control_loop(job: Job) -> Result<LoopResult, AppError> {
    let Job {
        preset,
        tunable,
        serve,
        mut cycles,
        pacing,
        rt_settings,
        startup_timeout,
        waypoints,
        child,
        stop,
        estop,
        progress,
        epoch_ns,
        mut sink,
        preflight,
    } = job;
    #[cfg(not(feature = "iceoryx2"))]
    let _ = (&tunable, serve);
    let mut keep_waiting = || {
        if stop.load(Ordering::Relaxed) {
            return Err(AppError::Startup(
                "interrupted while waiting for the drive".into(),
            ));
        }
        match &child {
            Some(c) => PlantChild::check_running(c),
            None => Ok(()),
        }
    };
    let backend = open_backend(&preset, startup_timeout, &mut keep_waiting)?;
    let mut ctl = Controller::connect(&preset, backend)?;
    tracing::info!(drive = %ctl.drive(), "session agreed");
    #[cfg(feature = "iceoryx2")]
    let (mut port, _commands) = if serve {
        ctl.serve();
        cycles = u64::MAX;
        let (port, end) = controller::command::channel();
        let thread = controller::service::CommandThread::start(
            &hal::ipc::IpcConfig::new(preset.runtime.service_prefix()),
            end,
            tunable.clone(),
            controller::service::Serving {
                drive: ctl.drive().to_string(),
                started: std::time::Instant::now(),
            },
        )
        .map_err(|e| AppError::Startup(e.to_string()))?;
        tracing::info!(
            service_prefix = preset.runtime.service_prefix(),
            "serving: holding position, taking goals"
        );
        (Some(port), Some(thread))
    } else {
        (None, None)
    };
    #[cfg(not(feature = "iceoryx2"))]
    let mut port: Option<controller::command::CommandPort> = None;
    if let Some((path, waypoints)) = &waypoints {
        let names: Vec<&str> = (0..preset.axes())
            .map(|i| preset.drive.axis[i].name())
            .collect();
        let duration = ctl
            .follow(waypoints, &names)
            .map_err(|e| AppError::Startup(format!("--trajectory {}: {e}", path.display())))?;
        cycles = ((duration + preset.controller.goal_time_s) / preset.controller.period_s).ceil()
            as u64
            + 1;
        tracing::info!(
            waypoints = waypoints.len(),
            duration_s = duration,
            "trajectory accepted"
        );
    }
    let mut _rt_guard = None;
    if let Some(settings) = &rt_settings {
        match rt::apply(settings) {
            Ok((p, guard)) => {
                _rt_guard = Some(guard);
                let _ = preflight.send(Ok(p));
            }
            Err(e) => {
                let _ = preflight.send(Err(e));
                return Err(AppError::Startup("real-time set-up failed".into()));
            }
        }
    }
    drop(preflight);
    let mut timing = TimingStats::default();
    // Over iceoryx2 the loop publishes its state every cycle for monitors
    // (`tdcctl watch`); it never waits on them.
    #[cfg(feature = "iceoryx2")]
    let mut stream = if serve || preset.runtime.backend == BackendKind::Iceoryx2 {
        let names: Vec<&str> = (0..preset.axes())
            .map(|i| preset.drive.axis[i].name())
            .collect();
        Some(
            controller::stream::StateStream::open(
                &hal::ipc::IpcConfig::new(preset.runtime.service_prefix()),
                &names,
            )
            .map_err(|e| AppError::Startup(e.to_string()))?,
        )
    } else {
        None
    };
    #[cfg(not(feature = "iceoryx2"))]
    let _ = BackendKind::Iceoryx2;
    let mut sessions = port
        .as_mut()
        .map(|p| Sessions::new(p, &stop, &estop, preset.controller.period_s));
    epoch_ns.store(controller::recorder::realtime_ns(), Ordering::Release);
    loop {
        #[cfg(feature = "iceoryx2")]
        let observer = stream
            .as_mut()
            .map(|s| s as &mut dyn controller::runtime::Observer);
        #[cfg(not(feature = "iceoryx2"))]
        let observer = None;
        let mut tee = Tee {
            first: observer,
            progress: &progress,
            axes: preset.axes(),
        };
        let ending = runtime::run_observed(
            &mut ctl,
            cycles,
            pacing,
            sink.as_mut(),
            Some(&mut tee),
            sessions.as_mut().map(Sessions::port),
            &stop,
            &estop,
            &mut timing,
        );
        let stop_error = ctl.stop().err();
        let reopened = match sessions.as_mut() {
            // Serving: a fault ended the session, the drive disabled. The service stays
            // up, faulted, answering status, until a reset and an enable open a new
            // session (or a stop ends the process).
            Some(s) => s.after(ctl, sink.as_mut(), || {
                open_backend(&preset, startup_timeout, &mut keep_waiting)
                    .and_then(|b| Controller::connect(&preset, b).map_err(AppError::from))
            }),
            None => Reopened::Kept(ctl),
        };
        let opened = sessions.as_ref().map_or(1, Sessions::opened);
        let summary = |port: Option<&controller::command::CommandPort>| {
            service_summary(
                #[cfg(feature = "iceoryx2")]
                stream.as_ref(),
                port,
                opened,
            )
        };
        match reopened {
            Reopened::Session(c) => ctl = c,
            Reopened::Kept(c) => {
                return Ok(LoopResult {
                    stats: *c.stats(),
                    sink,
                    timing,
                    ending,
                    stop_error,
                    supervisor: *c.supervisor(),
                    goal: c.goal(),
                    service: summary(port.as_ref()),
                });
            }
            Reopened::Stopped(ended) => {
                return Ok(LoopResult {
                    stats: ended.stats,
                    sink,
                    timing,
                    ending,
                    stop_error,
                    supervisor: ended.supervisor,
                    goal: ended.goal,
                    service: summary(port.as_ref()),
                });
            }
        }
    }
}
