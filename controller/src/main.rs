//! The `controller` binary: loads a preset, connects a backend, runs the loop on its own
//! thread, reports.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::Parser;
use config::runtime::{BackendKind, Mode, Overrun};
use config::{ConfigError, Preset, Source};
use controller::cycle::Controller;
use controller::recorder::{Layout, Overflow, RecordSink, Recorder};
use controller::report::{RecordingSummary, Summary};
use controller::rt::{self, RtSettings};
use controller::runtime::{self, Ending, OverrunPolicy, Pacing};
use controller::timing::TimingStats;
use hal::{DriveBackend, InProcess};
use plant_sim::SimPlant;

/// Runs the TDC control service on a preset (default: the embedded 1-DOF arm).
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    /// Preset file (TOML). Without it, the embedded preset named by --preset.
    #[arg(long, value_name = "PATH")]
    config: Option<PathBuf>,
    /// Embedded preset to use when --config is not given.
    #[arg(long, default_value = "pendulum", value_parser = embedded_names())]
    preset: String,
    /// Control law (overrides controller.law).
    #[arg(long, value_parser = ["tdc", "tdcsa", "tdcge"])]
    law: Option<String>,
    /// Run length in seconds (overrides controller.duration_s).
    #[arg(long, value_name = "S")]
    duration_s: Option<f64>,
    /// Drive backend (overrides runtime.backend).
    #[arg(long, value_parser = ["in-process", "iceoryx2"])]
    backend: Option<String>,
    /// Timing mode (overrides runtime.mode).
    #[arg(long, value_parser = ["lockstep", "realtime"])]
    mode: Option<String>,
    /// Prefix of the shared-memory service names (overrides runtime.service_prefix).
    #[arg(long, value_name = "PREFIX")]
    service_prefix: Option<String>,
    /// Override any preset key, validated like the file: --set controller.joint.0.mbar=0.5
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Write the summary as JSON.
    #[arg(long, value_name = "PATH")]
    summary_json: Option<PathBuf>,
    /// Record every cycle (CSV).
    #[arg(long, value_name = "PATH")]
    record: Option<PathBuf>,
}

fn embedded_names() -> clap::builder::PossibleValuesParser {
    clap::builder::PossibleValuesParser::new(config::EMBEDDED.map(|(n, _)| n))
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
    #[error("cycle {cycle}: overrun by {late_ns} ns with runtime.overrun = \"stop\"")]
    Overrun { cycle: u64, late_ns: u64 },
}

fn load(cli: &Cli) -> Result<Preset, ConfigError> {
    let source = match &cli.config {
        Some(path) => Source::file(path)?,
        None => Source::embedded(&cli.preset).ok_or_else(|| ConfigError::Override {
            arg: cli.preset.clone(),
            message: "no such embedded preset".into(),
        })?,
    };
    let mut overrides = Vec::new();
    let quoted = [
        ("controller.law", &cli.law),
        ("runtime.backend", &cli.backend),
        ("runtime.mode", &cli.mode),
        ("runtime.service_prefix", &cli.service_prefix),
    ];
    for (key, value) in quoted {
        if let Some(v) = value {
            overrides.push(format!("{key}={}", toml_string(v)));
        }
    }
    if let Some(d) = cli.duration_s {
        overrides.push(format!("controller.duration_s={d:?}"));
    }
    overrides.extend(cli.set.iter().cloned());
    config::load(&source, &overrides)
}

fn toml_string(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}

type Backend = Box<dyn DriveBackend + Send>;

fn open_backend(preset: &Preset) -> Result<(Backend, &'static str), AppError> {
    match preset.runtime.backend {
        BackendKind::InProcess => {
            let plant = SimPlant::from_preset(preset).map_err(|_| {
                AppError::Startup(format!(
                    "plant model of preset {} cannot be simulated",
                    preset.name()
                ))
            })?;
            Ok((
                Box::new(InProcess::new(plant, preset.controller.period_s)),
                "in-process",
            ))
        }
        BackendKind::Iceoryx2 => Err(AppError::Startup(
            "runtime.backend = \"iceoryx2\": this build has no shared-memory backend".into(),
        )),
    }
}

struct LoopResult {
    ctl: Controller<Backend>,
    sink: Option<RecordSink>,
    timing: TimingStats,
    ending: Ending,
    stop_error: Option<hal::HalError>,
}

fn log_preflight(preflight: &rt::Preflight) {
    for c in &preflight.checks {
        if c.ok {
            tracing::info!(setting = c.setting, got = %c.got, "preflight ok");
        } else {
            tracing::warn!(setting = c.setting, wanted = %c.wanted, got = %c.got, "PREFLIGHT FAILED: running degraded");
        }
    }
    let s = &preflight.system;
    tracing::info!(
        preemption = %s.preemption,
        rt_runtime_us = ?s.rt_runtime_us,
        isolated_cpus = %s.isolated_cpus,
        cpus = s.online_cpus,
        "kernel"
    );
    if !s.preemption.starts_with("PREEMPT_RT") {
        tracing::warn!("kernel is not PREEMPT_RT: expect occasional missed deadlines");
    }
    if s.rt_runtime_us.is_some_and(|r| r >= 0) {
        tracing::warn!(
            "RT throttling is on (sched_rt_runtime_us = {:?}): a runaway RT thread is cut off, \
             and so may the loop be; set it to -1 on a dedicated controller",
            s.rt_runtime_us
        );
    }
}

fn run(cli: &Cli, stop: Arc<AtomicBool>) -> Result<Summary, AppError> {
    let preset = load(cli)?;
    let (backend, backend_name) = open_backend(&preset)?;
    let realtime = preset.runtime.mode == Mode::Realtime;
    let rt_settings = if realtime {
        RtSettings {
            priority: preset.runtime.priority,
            cpu: preset.runtime.cpu,
            lock_memory: preset.runtime.lock_memory,
            timer_slack_ns: Some(preset.runtime.timer_slack_ns),
            prefault_stack_bytes: preset.runtime.prefault_stack_bytes,
            cpu_dma_latency_us: preset.runtime.cpu_dma_latency_us,
            allow_degraded: preset.runtime.allow_degraded,
        }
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

    let (sink, recorder) = match &cli.record {
        Some(path) => {
            let layout = Layout {
                axis_names: (0..preset.axes())
                    .map(|i| preset.drive.axis[i].name().to_owned())
                    .collect(),
                timing: realtime,
            };
            let overflow = if realtime {
                Overflow::DropAndCount
            } else {
                Overflow::Wait
            };
            let (s, r) = Recorder::start(path, layout, preset.runtime.record_queue, overflow)
                .map_err(|e| {
                    AppError::Startup(format!("{}: cannot create recording: {e}", path.display()))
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
    let mut ctl = Controller::new(&preset, backend);
    let mut sink = sink;
    // The loop thread applies its real-time settings and hands the preflight back over a
    // channel; everything a person reads is logged here, never on the loop thread.
    let (preflight_tx, preflight_rx) = std::sync::mpsc::channel();
    let loop_thread = std::thread::Builder::new()
        .name("control-loop".into())
        .stack_size(16 << 20)
        .spawn(move || -> Result<LoopResult, AppError> {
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
            ctl.start()?;
            let ending = runtime::run(&mut ctl, cycles, pacing, sink.as_mut(), &stop, &mut timing);
            let stop_error = ctl.stop().err();
            Ok(LoopResult { ctl, sink, timing, ending, stop_error })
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
        log_preflight(&preflight);
    }
    let result = loop_thread
        .join()
        .map_err(|_| AppError::Startup("control thread panicked".into()))?;
    let (summary, ending) = match result {
        Ok(LoopResult {
            ctl,
            sink,
            timing,
            ending,
            stop_error,
        }) => {
            if let Some(e) = stop_error {
                tracing::warn!("disabling command failed: {e}");
            }
            let mut summary = Summary::new(&preset, backend_name, ctl.stats());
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
            if let (Some(sink), Some(recorder)) = (sink, recorder) {
                let lost = sink.lost();
                drop(sink);
                let path = recorder.path().display().to_string();
                let report = recorder
                    .finish()
                    .map_err(|e| AppError::Startup(format!("{path}: recording failed: {e}")))?;
                if lost > 0 {
                    tracing::warn!(
                        lost,
                        "recorder queue overflowed: {lost} cycles are missing from {path}"
                    );
                }
                summary.recording = Some(RecordingSummary {
                    path,
                    rows: report.rows,
                    lost,
                });
            }
            (summary, ending)
        }
        Err(e) => return Err(e),
    };
    #[allow(clippy::print_stdout)]
    {
        print!("{}", summary.table(&preset));
    }
    if let Some(path) = &cli.summary_json {
        let text =
            serde_json::to_string_pretty(&summary).map_err(|e| AppError::Startup(e.to_string()))?;
        std::fs::write(path, text + "\n").map_err(|e| {
            AppError::Startup(format!("{}: cannot write summary: {e}", path.display()))
        })?;
    }
    match ending {
        Ending::Completed => Ok(summary),
        Ending::Interrupted => {
            tracing::info!("interrupted: drive disabled, run stopped early");
            Ok(summary)
        }
        Ending::Overrun { cycle, late_ns } => Err(AppError::Overrun { cycle, late_ns }),
        Ending::Failed(e) => Err(e.into()),
    }
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    if let Err(e) = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed)) {
        eprintln!("error: cannot install the Ctrl-C handler: {e}");
        return ExitCode::FAILURE;
    }
    match run(&cli, stop) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
