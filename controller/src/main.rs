//! The `controller` binary: loads a preset, connects a backend, runs the loop on its own
//! thread, reports.
//!
//! With `--backend iceoryx2` the drive is another process on shared memory (`plant-sim`
//! or a drive-I/O process) found by its service prefix; `--spawn-plant` starts
//! `plant-sim` as a child on the same preset, waits for it, and stops and reaps it at
//! the end.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use clap::Parser;
use config::runtime::{BackendKind, Mode, Overrun};
use config::{ConfigError, Preset};
use controller::cycle::{Controller, StartError, TrackingStats};
use controller::recorder::{Layout, Overflow, RecordFile, RecordSink, Recorder};
use controller::report::{EndingKind, RecordingSummary, Summary, SupervisorSummary, TripSummary};
use controller::rt::{self, RtSettings};
use controller::runtime::{self, Ending, OverrunPolicy, Pacing};
use controller::timing::TimingStats;

mod app;

use app::backend::{backend_name, open_backend};
use app::child::PlantChild;

/// Runs the TDC control service on a preset (default: the embedded 1-DOF arm).
#[derive(Debug, Parser)]
#[command(version = env!("TDC_VERSION"), about)]
struct Cli {
    #[command(flatten)]
    preset: config::cli::PresetArgs,
    /// Control law (overrides controller.law).
    #[arg(long, value_parser = config::cli::law_names())]
    law: Option<String>,
    /// Run length in seconds (overrides controller.duration_s).
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    duration_s: Option<f64>,
    /// Follow the waypoints of a CSV file (header `t_s,<axis name>,…`, positions in SI
    /// units, optional `<axis name>_vel` and `<axis name>_acc` columns) instead of the
    /// built-in trajectory; the run ends when the goal is reached.
    #[arg(long, value_name = "FILE.csv", conflicts_with = "duration_s")]
    trajectory: Option<PathBuf>,
    /// Serve: after the handshake hold the current position and take goals from other
    /// processes (`tdcctl move`, `tdcctl trajectory`, `tdcctl stop`) until stopped
    /// (Ctrl-C: a controlled stop, then the drive disabled).
    #[arg(long, conflicts_with_all = ["duration_s", "trajectory"])]
    serve: bool,
    /// Drive backend (overrides runtime.backend).
    #[arg(long, value_parser = ["in-process", "iceoryx2"])]
    backend: Option<String>,
    /// Write the summary as JSON.
    #[arg(long, value_name = "PATH")]
    summary_json: Option<PathBuf>,
    /// Record every cycle: CSV, or MCAP if PATH ends in .mcap.
    #[arg(long, value_name = "PATH")]
    record: Option<PathBuf>,
    /// Start plant-sim as a child process on the same preset, --set overrides, service
    /// prefix and mode (with --backend iceoryx2), and stop it at the end.
    #[arg(long)]
    spawn_plant: bool,
    /// The plant-sim executable for --spawn-plant (default: next to this executable).
    #[arg(long, value_name = "PATH")]
    plant_sim: Option<PathBuf>,
    /// Raise the emergency stop on the service prefix (every controller and drive
    /// there goes to its safe output at once, latched) and exit.
    #[arg(long)]
    estop: bool,
    /// Log the run's progress (time, rate, overruns, wake-up max, max |e|) every this
    /// many seconds of wall time, on a thread of its own; 0: never.
    #[arg(long, value_name = "S", default_value_t = 5.0)]
    progress_s: f64,
    /// Write an embedded preset's TOML to stdout (to edit and pass with --config) and
    /// exit.
    #[arg(long, value_name = "NAME", value_parser = clap::builder::PossibleValuesParser::new(config::EMBEDDED.map(|(n, _)| n)))]
    print_preset: Option<String>,
    /// How long to wait for the drive to come up and answer the handshake (iceoryx2).
    #[arg(
        long,
        value_name = "S",
        default_value_t = 10.0,
        allow_negative_numbers = true
    )]
    startup_timeout_s: f64,
}

#[derive(Debug, thiserror::Error)]
enum AppError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("{0}")]
    Startup(String),
    #[error(transparent)]
    Rt(#[from] rt::RtError),
    #[error(transparent)]
    Run(#[from] controller::RunError),
    #[error(transparent)]
    Session(#[from] StartError),
    #[error("cycle {cycle}: overrun by {late_ns} ns with runtime.overrun = \"stop\"")]
    Overrun { cycle: u64, late_ns: u64 },
    #[error("{0}")]
    Recording(String),
    #[error("cycle {cycle}: emergency stop: the drive was disabled")]
    EmergencyStop { cycle: u64 },
}

impl AppError {
    /// The ending this error is, for the exit code.
    fn ending(&self) -> EndingKind {
        match self {
            Self::Run(
                controller::RunError::DriveFault { .. }
                | controller::RunError::Trip { .. }
                | controller::RunError::Stopped { .. },
            )
            | Self::Overrun { .. }
            | Self::EmergencyStop { .. } => EndingKind::Fault,
            _ => EndingKind::Error,
        }
    }
}

fn load(cli: &Cli) -> Result<config::tunable::Tunable, ConfigError> {
    let mut overrides = Vec::new();
    for (key, value) in [
        ("controller.law", &cli.law),
        ("runtime.backend", &cli.backend),
    ] {
        if let Some(v) = value {
            overrides.push(config::string_override(key, v));
        }
    }
    if let Some(d) = cli.duration_s {
        overrides.push(format!("controller.duration_s={d:?}"));
    }
    cli.preset.tunable(&overrides)
}

struct LoopResult {
    stats: TrackingStats,
    sink: Option<RecordSink>,
    timing: TimingStats,
    ending: Ending,
    stop_error: Option<hal::HalError>,
    supervisor: controller::supervisor::Supervisor,
    goal: controller::cycle::Goal,
    service: Option<serde_json::Value>,
}

fn run(cli: &Cli, stop: Arc<AtomicBool>) -> Result<EndingKind, AppError> {
    if let Some(name) = &cli.print_preset {
        let text = config::EMBEDDED
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, t)| *t)
            .unwrap_or_default();
        use std::io::Write as _;
        std::io::stdout()
            .write_all(text.as_bytes())
            .map_err(|e| AppError::Startup(format!("--print-preset: cannot write: {e}")))?;
        return Ok(EndingKind::Completed);
    }
    let tunable = load(cli)?;
    let preset = *tunable.preset();
    if cli.estop {
        return raise_estop(&preset);
    }
    let backend_name = backend_name(preset.runtime.backend);
    if !(cli.startup_timeout_s.is_finite()
        && cli.startup_timeout_s > 0.0
        && cli.startup_timeout_s <= 3600.0)
    {
        return Err(AppError::Startup(format!(
            "--startup-timeout-s {}: must be a finite number of seconds in (0, 3600]",
            cli.startup_timeout_s
        )));
    }
    let startup_timeout = Duration::from_secs_f64(cli.startup_timeout_s);
    if preset.runtime.backend == BackendKind::InProcess
        && let Some((n, f)) = preset
            .plant
            .faults
            .iter()
            .enumerate()
            .find(|(_, f)| f.kind.is_transport())
    {
        return Err(AppError::Startup(format!(
            "plant.fault[{n}].kind = {}: a transport fault needs a drive process              (--backend iceoryx2 --spawn-plant); the in-process backend has no wire",
            f.kind.name()
        )));
    }
    let serve = cli.serve;
    #[cfg(not(feature = "iceoryx2"))]
    if serve {
        return Err(AppError::Startup(
            "--serve needs the iceoryx2 feature (the command service)".into(),
        ));
    }
    let plant = if cli.spawn_plant {
        if preset.runtime.backend != BackendKind::Iceoryx2 {
            return Err(AppError::Startup(
                "--spawn-plant needs --backend iceoryx2 (runtime.backend): the in-process \
                 backend has the plant linked in"
                    .into(),
            ));
        }
        Some(PlantChild::spawn(cli, &preset)?)
    } else {
        None
    };
    let child = plant.as_ref().map(|p| Arc::clone(&p.child));
    let realtime = preset.runtime.mode == Mode::Realtime;
    let rt_settings = if realtime {
        preset.runtime.rt_settings()
    } else {
        RtSettings::NONE
    };
    let period_ns = (preset.controller.period_s * 1e9).round() as u64;
    let pacing = if realtime {
        let overrun = match preset.runtime.overrun {
            Overrun::Skip => OverrunPolicy::Skip,
            Overrun::Stop => OverrunPolicy::Stop,
        };
        Pacing::Realtime { period_ns, overrun }
    } else {
        Pacing::Lockstep
    };

    // A trajectory file is read and checked before anything starts (and before any
    // output is created: neither may be it); the plan is built from the drive's first
    // positions, after the handshake.
    let waypoints = match &cli.trajectory {
        Some(path) => {
            let waypoints = read_trajectory(path, &preset)?;
            for (flag, out) in [
                ("--record", &cli.record),
                ("--summary-json", &cli.summary_json),
            ] {
                if let Some(out) = out
                    && same_file(path, out)
                {
                    return Err(AppError::Startup(format!(
                        "{flag} {} is the trajectory file --trajectory {}: give each its own",
                        out.display(),
                        path.display()
                    )));
                }
            }
            Some((path.clone(), waypoints))
        }
        None => None,
    };
    let waypoints_for_summary = waypoints.as_ref().map(|(p, w)| (p.clone(), w.len()));

    // Both output files are created before anything runs: an unwritable path is a
    // start-up error, and the two may not be one file. A FIFO, a socket or a directory
    // is refused at once (the open would block past every signal but SIGKILL).
    for (flag, out) in [
        ("--record", &cli.record),
        ("--summary-json", &cli.summary_json),
    ] {
        if let Some(out) = out {
            config::input::refuse_as_output(out)
                .map_err(|e| AppError::Startup(format!("{flag} {e}")))?;
        }
    }
    let summary_file = match &cli.summary_json {
        Some(path) => Some(std::fs::File::create(path).map_err(|e| {
            AppError::Startup(format!(
                "--summary-json {}: cannot create: {e}",
                path.display()
            ))
        })?),
        None => None,
    };
    // Live figures every few seconds, logged off the loop.
    if !(cli.progress_s.is_finite() && (0.0..=3600.0).contains(&cli.progress_s)) {
        return Err(AppError::Startup(format!(
            "--progress-s {}: must be in [0, 3600] (0: no progress lines)",
            cli.progress_s
        )));
    }
    let progress = Arc::new(controller::progress::Progress::default());
    let loop_progress = Arc::clone(&progress);
    let _reporter = if cli.progress_s > 0.0 {
        let (unit, scale) = controller::cycle::display_unit(&preset);
        let finite = (!serve && cli.trajectory.is_none()).then_some(preset.controller.duration_s);
        Some(
            controller::progress::Reporter::start(
                Arc::clone(&progress),
                std::time::Duration::from_secs_f64(cli.progress_s),
                finite,
                unit,
                scale,
            )
            .map_err(|e| AppError::Startup(format!("cannot start the progress thread: {e}")))?,
        )
    } else {
        None
    };
    // The wall clock at the loop's t = 0, for the MCAP log times.
    let epoch_ns = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let loop_epoch = Arc::clone(&epoch_ns);
    let (sink, recorder) = match &cli.record {
        Some(path) => {
            let file = RecordFile::create(path).map_err(|e| {
                AppError::Startup(format!("--record {}: cannot create: {e}", path.display()))
            })?;
            if let (Some(summary), Some(summary_path)) = (&summary_file, &cli.summary_json)
                && file.is_same_file(summary)
            {
                return Err(AppError::Startup(format!(
                    "--record {} and --summary-json {} are the same file: give each its own",
                    path.display(),
                    summary_path.display()
                )));
            }
            let mut metadata = std::collections::BTreeMap::new();
            for (k, v) in [
                ("version", env!("CARGO_PKG_VERSION").to_owned()),
                ("commit", env!("TDC_COMMIT").to_owned()),
                ("preset", preset.name().to_owned()),
                ("source", tunable.label().to_owned()),
                ("digest", tunable.digest()),
                ("overrides", tunable.overrides().join(" ")),
                ("law", preset.controller.law.name().to_owned()),
                (
                    "mode",
                    if realtime { "realtime" } else { "lockstep" }.to_owned(),
                ),
                ("backend", backend_name.to_owned()),
                ("period_s", format!("{:?}", preset.controller.period_s)),
                (
                    "kernel",
                    std::fs::read_to_string("/proc/sys/kernel/osrelease")
                        .map_or_else(|_| "unknown".to_owned(), |s| s.trim().to_owned()),
                ),
            ] {
                metadata.insert(k.to_owned(), v);
            }
            let layout = Layout {
                axis_names: (0..preset.axes())
                    .map(|i| preset.drive.axis[i].name().to_owned())
                    .collect(),
                timing: realtime,
                epoch_ns: Arc::clone(&epoch_ns),
                metadata,
                preset_toml: Some(tunable.text()),
                position_unit: match preset.drive.axis[0].kind {
                    config::AxisKind::Rotary => "rad".into(),
                    config::AxisKind::Linear => "m".into(),
                },
                command_unit: preset.drive.mode.unit().into(),
            };
            let overflow = if realtime {
                Overflow::DropAndCount
            } else {
                Overflow::Wait
            };
            let (s, r) = Recorder::start_on(file, layout, preset.runtime.record_queue, overflow)
                .map_err(|e| {
                    AppError::Startup(format!(
                        "{}: cannot start the recorder: {e}",
                        path.display()
                    ))
                })?;
            (Some(s), Some(r))
        }
        None => (None, None),
    };

    let cycles = (preset.controller.duration_s / preset.controller.period_s).round() as u64;
    tracing::info!(
        plant = preset.name(),
        law = preset.controller.law.name(),
        backend = backend_name,
        mode = if realtime { "realtime" } else { "lockstep" },
        cycles,
        "starting"
    );
    let mut sink = sink;
    let loop_stop = Arc::clone(&stop);
    // The emergency stop: SIGUSR1, and over iceoryx2 the prefix's e-stop event.
    let estop = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGUSR1, Arc::clone(&estop))
        .map_err(|e| AppError::Startup(format!("cannot install the SIGUSR1 handler: {e}")))?;
    #[cfg(feature = "iceoryx2")]
    let _watcher = if preset.runtime.backend == BackendKind::Iceoryx2 {
        Some(
            hal::ipc::estop::EstopWatcher::start(
                &hal::ipc::IpcConfig::new(preset.runtime.service_prefix()),
                Arc::clone(&estop),
            )
            .map_err(|e| AppError::Startup(e.to_string()))?,
        )
    } else {
        None
    };
    // The operator's stop and e-stop, on a path no other user can take away
    // (api::operator), wherever other processes reach this controller.
    let _operator = if serve || preset.runtime.backend == BackendKind::Iceoryx2 {
        let op = api::operator::OperatorSocket::serve(
            &api::operator::runtime_dir(),
            preset.runtime.service_prefix(),
            Arc::clone(&stop),
            Arc::clone(&estop),
        )
        .map_err(|e| AppError::Startup(format!("the operator socket: {e}")))?;
        tracing::info!(path = %op.path().display(), "operator stop and e-stop");
        Some(op)
    } else {
        None
    };
    let loop_estop = Arc::clone(&estop);
    // The loop thread applies its real-time settings and hands the preflight back over a
    // channel; everything a person reads is logged here, never on the loop thread.
    let (preflight_tx, preflight_rx) = std::sync::mpsc::channel();
    let loop_thread = std::thread::Builder::new()
        .name("control-loop".into())
        .stack_size(16 << 20)
        .spawn(move || -> Result<LoopResult, AppError> {
            let stop = loop_stop;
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
            let mut cycles = cycles;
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
            if let Some((path, waypoints)) = &waypoints {
                let names: Vec<&str> = (0..preset.axes())
                    .map(|i| preset.drive.axis[i].name())
                    .collect();
                let duration = ctl.follow(waypoints, &names).map_err(|e| {
                    AppError::Startup(format!("--trajectory {}: {e}", path.display()))
                })?;
                cycles = ((duration + preset.controller.goal_time_s) / preset.controller.period_s)
                    .ceil() as u64
                    + 1;
                tracing::info!(
                    waypoints = waypoints.len(),
                    duration_s = duration,
                    "trajectory accepted"
                );
            }
            let mut _rt_guard = None;
            if realtime {
                match rt::apply(&rt_settings) {
                    Ok((preflight, guard)) => {
                        _rt_guard = Some(guard);
                        let _ = preflight_tx.send(Ok(preflight));
                    }
                    Err(e) => {
                        let _ = preflight_tx.send(Err(e));
                        return Err(AppError::Startup("real-time set-up failed".into()));
                    }
                }
            }
            drop(preflight_tx);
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
            #[cfg_attr(not(feature = "iceoryx2"), allow(unused_mut, unused_variables))]
            let mut sessions = 1u64;
            // The summary's `service` section, from either end of the session loop.
            macro_rules! service_summary {
                () => {{
                let mut service = serde_json::Map::new();
                #[cfg(feature = "iceoryx2")]
                if let Some(s) = &stream {
                    let (dropped, failed) = s.losses();
                    service.insert(
                        "state_stream".into(),
                        serde_json::json!({"samples": s.published(), "dropped": dropped,
                            "send_failed": failed}),
                    );
                }
                #[cfg(feature = "iceoryx2")]
                if let Some(p) = &port {
                    service.insert("sessions".into(), sessions.into());
                    service.insert(
                        "commands".into(),
                        serde_json::json!({"lost_events": p.lost_events,
                            "setpoints_taken": p.setpoints_taken,
                            "setpoints_skipped": p.setpoints_skipped}),
                    );
                }
                    (!service.is_empty()).then_some(serde_json::Value::Object(service))
                }};
            }
            loop_epoch.store(controller::recorder::realtime_ns(), Ordering::Release);
            let (ending, stop_error) = loop {
                #[cfg(feature = "iceoryx2")]
                let observer = stream
                    .as_mut()
                    .map(|s| s as &mut dyn controller::runtime::Observer);
                #[cfg(not(feature = "iceoryx2"))]
                let observer = None;
                #[cfg(feature = "iceoryx2")]
                let commands = port.as_mut();
                #[cfg(not(feature = "iceoryx2"))]
                let commands = None;
                let mut tee = controller::progress::Tee {
                    first: observer,
                    progress: &loop_progress,
                    axes: preset.axes(),
                };
                let ending = runtime::run_observed(
                    &mut ctl,
                    cycles,
                    pacing,
                    sink.as_mut(),
                    Some(&mut tee),
                    commands,
                    &stop,
                    &loop_estop,
                    &mut timing,
                );
                let stop_error = ctl.stop().err();
                #[cfg(feature = "iceoryx2")]
                if let Some(port) = port.as_mut()
                    && ctl.supervisor().state() == controller::supervisor::State::Faulted
                {
                    // Serving: a fault ended the session, the drive disabled. The service
                    // stays up, faulted, answering status, until a reset and an enable
                    // open a new session (or a stop ends the process).
                    let mut enable = None;
                    while enable.is_none() && !stop.load(Ordering::Relaxed) {
                        enable = port.between(&mut ctl, loop_estop.load(Ordering::Relaxed));
                        if let Some(s) = sink.as_mut() {
                            if let Some(note) = port.take_note() {
                                s.push_note(&note);
                            }
                            while let Some(t) = ctl.pop_transition() {
                                s.push_transition(&t);
                            }
                        }
                        std::thread::sleep(std::time::Duration::from_millis(2));
                    }
                    if let Some(mut id) = enable {
                        // The ended session's ports go first: the new one opens the same.
                        let ended_at = ctl.next_session_cycle();
                        let ended = LoopResult {
                            stats: *ctl.stats(),
                            sink: None,
                            timing: TimingStats::default(),
                            ending,
                            stop_error,
                            supervisor: *ctl.supervisor(),
                            goal: ctl.goal(),
                            service: None,
                        };
                        let reference = ctl.last_reference();
                        drop(ctl);
                        // Until a handshake succeeds: a failed one leaves the service up,
                        // faulted (`SessionRefused`), taking resets, sets and enables.
                        let mut detached: Option<controller::command::Detached> = None;
                        loop {
                            let next = open_backend(&preset, startup_timeout, &mut keep_waiting)
                                .and_then(|b| {
                                    Controller::connect(&preset, b).map_err(AppError::from)
                                });
                            match next {
                                Ok(c) => {
                                    ctl = c;
                                    tracing::info!(drive = %ctl.drive(), "session agreed (enabled)");
                                    ctl.resume_at(ended_at);
                                    ctl.serve();
                                    sessions += 1;
                                    port.session_started(&mut ctl, id);
                                    break;
                                }
                                Err(e) => {
                                    tracing::warn!(error = %e, "enable: no new session");
                                    port.session_failed(id, e.to_string());
                                    let d = detached.get_or_insert_with(|| {
                                        controller::command::Detached::new(
                                            ended.supervisor,
                                            ended_at,
                                            preset.controller.period_s,
                                            reference,
                                        )
                                    });
                                    d.refused();
                                    let mut again = None;
                                    while again.is_none() && !stop.load(Ordering::Relaxed) {
                                        again = port.between(d, loop_estop.load(Ordering::Relaxed));
                                        if let Some(s) = sink.as_mut() {
                                            if let Some(note) = port.take_note() {
                                                s.push_note(&note);
                                            }
                                            while let Some(t) = d.pop_transition() {
                                                s.push_transition(&t);
                                            }
                                        }
                                        std::thread::sleep(std::time::Duration::from_millis(2));
                                    }
                                    match again {
                                        Some(next_id) => id = next_id,
                                        None => {
                                            return Ok(LoopResult {
                                                sink,
                                                timing,
                                                supervisor: *controller::command::Idle::supervisor(d),
                                                service: service_summary!(),
                                                ..ended
                                            });
                                        }
                                    }
                                }
                            }
                        }
                        continue;
                    }
                }
                break (ending, stop_error);
            };
            Ok(LoopResult {
                stats: *ctl.stats(),
                sink,
                timing,
                ending,
                stop_error,
                supervisor: *ctl.supervisor(),
                goal: ctl.goal(),
                service: service_summary!(),
            })
        })
        .map_err(|e| AppError::Startup(format!("cannot start the control thread: {e}")))?;
    if let Ok(preflight) = preflight_rx.recv() {
        let preflight = match preflight {
            Ok(p) => p,
            Err(e) => {
                let _ = loop_thread.join();
                return Err(e.into());
            }
        };
        rt::log_preflight(&preflight);
    }
    let result = loop_thread
        .join()
        .map_err(|_| AppError::Startup("control thread panicked".into()))?;
    // The drive is disabled and the loop's end of the services released: stop the child.
    drop(plant);
    let (summary, ending, recording_error) = match result {
        Ok(LoopResult {
            stats,
            sink,
            timing,
            ending,
            stop_error,
            supervisor,
            goal,
            service,
        }) => {
            if let Some(e) = stop_error {
                tracing::warn!("disabling command failed: {e}");
            }
            for t in supervisor.transitions() {
                if t.to == controller::supervisor::State::Faulted {
                    tracing::warn!(
                        cycle = t.cycle,
                        "supervisor: {} -> {}: {}",
                        t.from.name(),
                        t.to.name(),
                        t.cause
                    );
                } else {
                    tracing::info!(
                        cycle = t.cycle,
                        "supervisor: {} -> {}: {}",
                        t.from.name(),
                        t.to.name(),
                        t.cause
                    );
                }
            }
            let mut summary = Summary::new(&preset, backend_name, &stats);
            summary.supervisor = Some(SupervisorSummary::of(&supervisor, &preset));
            summary.service = service;
            if let Some(v) = summary.service.as_ref()
                && (v["state_stream"]["dropped"].as_u64().unwrap_or(0) > 0
                    || v["state_stream"]["send_failed"].as_u64().unwrap_or(0) > 0
                    || v["commands"]["lost_events"].as_u64().unwrap_or(0) > 0)
            {
                tracing::warn!(service = %v, "the service lost samples or events");
            }
            if let Some((path, waypoints)) = &waypoints_for_summary {
                summary.trajectory = Some(controller::report::TrajectorySummary::of(
                    &path.display().to_string(),
                    *waypoints,
                    &goal,
                ));
            }
            if realtime {
                let t = timing.summary();
                tracing::info!(
                    overruns = t.overruns,
                    skipped = t.skipped_periods,
                    wake_p99_us = t.wake_latency.p99_us,
                    "timing"
                );
                summary.timing =
                    Some(serde_json::to_value(t).map_err(|e| AppError::Startup(e.to_string()))?);
            }
            let mut recording_error = None;
            if let (Some(sink), Some(recorder)) = (sink, recorder) {
                let lost = sink.lost();
                let lost_transitions = sink.lost_transitions();
                let pushed = sink.pushed();
                drop(sink);
                let path = recorder.path().display().to_string();
                let recorder_path = &recorder.path().to_owned();
                let (rows, error) = match recorder.finish() {
                    Ok(report) => (report.rows, None),
                    Err(e) => {
                        let text = format!("{path}: recording failed: {e}");
                        recording_error = Some(text.clone());
                        (0, Some(text))
                    }
                };
                if lost_transitions > 0 {
                    tracing::warn!(
                        lost_transitions,
                        "recorder queue overflowed: {lost_transitions} supervisor transitions \
                         are missing from {path} (the summary has them)"
                    );
                }
                if lost > 0 {
                    tracing::warn!(
                        lost,
                        "recorder queue overflowed: {lost} cycles are missing from {path}"
                    );
                }
                summary.recording = Some(RecordingSummary {
                    path,
                    rows: match error {
                        // What the disk took, not what the writer was given.
                        Some(_) => controller::recorder::whole_rows_on_disk(recorder_path)
                            .unwrap_or(pushed),
                        None => rows,
                    },
                    lost,
                    error,
                });
            }
            let (kind, reason) = match (&ending, &recording_error) {
                (Ending::Completed, None) => (EndingKind::Completed, None),
                (Ending::Interrupted, None) => (EndingKind::Interrupted, None),
                (Ending::Overrun { cycle, late_ns }, _) => (
                    EndingKind::Fault,
                    Some(
                        AppError::Overrun {
                            cycle: *cycle,
                            late_ns: *late_ns,
                        }
                        .to_string(),
                    ),
                ),
                (
                    Ending::Failed(
                        e @ (controller::RunError::DriveFault { .. }
                        | controller::RunError::Trip { .. }
                        | controller::RunError::Stopped { .. }
                        | controller::RunError::NotEnabled { .. }),
                    ),
                    _,
                ) => (EndingKind::Fault, Some(e.to_string())),
                (Ending::Failed(e), _) => (EndingKind::Error, Some(e.to_string())),
                (Ending::EmergencyStop { cycle }, _) => (
                    EndingKind::Fault,
                    Some(AppError::EmergencyStop { cycle: *cycle }.to_string()),
                ),
                (_, Some(r)) => (EndingKind::Error, Some(r.clone())),
                (Ending::RecordingFailed { cycle }, None) => (
                    EndingKind::Error,
                    Some(format!("cycle {cycle}: the recording failed")),
                ),
            };
            summary.ending = kind;
            summary.reason = reason;
            if let Ending::Failed(
                controller::RunError::Trip { trip, reaction }
                | controller::RunError::Stopped {
                    trip,
                    reaction: reaction @ controller::envelope::Reaction::ControlledStop,
                },
            ) = ending
            {
                summary.trip = Some(TripSummary {
                    limit: trip.limit.name().to_owned(),
                    axis: trip.axis,
                    axis_name: preset.drive.axis[trip.axis].name().to_owned(),
                    value: trip.value,
                    bound: trip.bound,
                    cycle: trip.cycle,
                    reaction: reaction.name().to_owned(),
                });
            }
            (summary, ending, recording_error)
        }
        Err(e) => return Err(e),
    };
    #[allow(clippy::print_stdout)]
    {
        print!("{}", summary.table(&preset));
    }
    if let (Some(mut file), Some(path)) = (summary_file, &cli.summary_json) {
        use std::io::Write as _;
        let text =
            serde_json::to_string_pretty(&summary).map_err(|e| AppError::Startup(e.to_string()))?;
        file.write_all((text + "\n").as_bytes())
            .and_then(|()| file.sync_all())
            .map_err(|e| {
                AppError::Startup(format!("{}: cannot write summary: {e}", path.display()))
            })?;
    }
    if let Some(e) = recording_error {
        return Err(AppError::Recording(e));
    }
    match ending {
        Ending::Completed => Ok(EndingKind::Completed),
        Ending::Interrupted => {
            tracing::info!("interrupted: drive disabled, run stopped early");
            Ok(EndingKind::Interrupted)
        }
        Ending::Overrun { cycle, late_ns } => Err(AppError::Overrun { cycle, late_ns }),
        Ending::Failed(e) => Err(e.into()),
        Ending::RecordingFailed { cycle } => Err(AppError::Recording(format!(
            "cycle {cycle}: the recording failed"
        ))),
        Ending::EmergencyStop { cycle } => Err(AppError::EmergencyStop { cycle }),
    }
}

/// `--estop`: raises the prefix's emergency stop and exits.
/// Whether two paths name one existing file (device and inode).
fn same_file(a: &std::path::Path, b: &std::path::Path) -> bool {
    use std::os::unix::fs::MetadataExt as _;
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
        _ => false,
    }
}

/// The waypoints of a trajectory CSV, read up to 32 MiB.
fn read_trajectory(
    path: &std::path::Path,
    preset: &Preset,
) -> Result<Vec<controller::plan::Waypoint>, AppError> {
    let label = path.display().to_string();
    let text = config::input::read_text(path, config::input::MAX_TRAJECTORY_BYTES)
        .map_err(|e| AppError::Startup(format!("--trajectory {e}")))?;
    let names: Vec<&str> = (0..preset.axes())
        .map(|i| preset.drive.axis[i].name())
        .collect();
    controller::plan::parse_csv(&label, &text, &names)
        .map_err(|e| AppError::Startup(format!("--trajectory {e}")))
}

fn raise_estop(preset: &Preset) -> Result<EndingKind, AppError> {
    #[cfg(feature = "iceoryx2")]
    {
        let prefix = preset.runtime.service_prefix();
        // Over the e-stop event and over the operator's socket: raised if either takes it.
        let event = hal::ipc::estop::raise(&hal::ipc::IpcConfig::new(prefix));
        let socket = api::operator::send(
            &api::operator::runtime_dir(),
            prefix,
            api::operator::Request::Estop,
        );
        match (event, socket) {
            (Err(e), Err(s)) => Err(AppError::Startup(format!(
                "the emergency stop reached nothing on {prefix}: the event: {e}; the \
                 operator's socket: {s}"
            ))),
            (event, socket) => {
                tracing::warn!(
                    service_prefix = prefix,
                    watchers = event.as_ref().map_or(0, |n| *n),
                    operator_socket = socket.is_ok(),
                    "emergency stop raised"
                );
                Ok(EndingKind::Completed)
            }
        }
    }
    #[cfg(not(feature = "iceoryx2"))]
    {
        let _ = preset;
        Err(AppError::Startup(
            "--estop: this build has no shared-memory transport".into(),
        ))
    }
}

fn main() -> ExitCode {
    if let Err(e) = config::cli::init_logging("info") {
        eprintln!("error: {e}");
        return ExitCode::from(2);
    }
    let cli: Cli = config::cli::parse();
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    if let Err(e) = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed)) {
        eprintln!("error: cannot install the Ctrl-C handler: {e}");
        return ExitCode::FAILURE;
    }
    match run(&cli, stop) {
        Ok(kind) => ExitCode::from(kind.exit_code()),
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.ending().exit_code())
        }
    }
}
