//! The `controller` binary's command line, its errors and the preset it loads.

use std::path::PathBuf;

use clap::Parser;
use config::ConfigError;
use config::runtime::BackendKind;
use controller::cycle::StartError;
use controller::report::EndingKind;
use controller::rt;

/// Runs the TDC control service on a preset (default: the embedded 1-DOF arm).
#[derive(Debug, Parser)]
#[command(version = env!("TDC_VERSION"), about)]
pub(crate) struct Cli {
    #[command(flatten)]
    pub(crate) preset: config::cli::PresetArgs,
    /// Control law (overrides controller.law).
    #[arg(long, value_parser = config::cli::law_names())]
    pub(crate) law: Option<String>,
    /// Run length in seconds (overrides controller.duration_s).
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub(crate) duration_s: Option<f64>,
    /// Follow the waypoints of a CSV file (header `t_s,<axis name>,…`, positions in SI
    /// units, optional `<axis name>_vel` and `<axis name>_acc` columns) instead of the
    /// built-in trajectory; the run ends when the goal is reached.
    #[arg(long, value_name = "FILE.csv", conflicts_with = "duration_s")]
    pub(crate) trajectory: Option<PathBuf>,
    /// Serve: after the handshake hold the current position and take goals from other
    /// processes (`tdcctl move`, `tdcctl trajectory`, `tdcctl stop`) until stopped
    /// (Ctrl-C: a controlled stop, then the drive disabled).
    #[arg(long, conflicts_with_all = ["duration_s", "trajectory"])]
    pub(crate) serve: bool,
    /// Drive backend (overrides runtime.backend).
    #[arg(long, value_parser = ["in-process", "iceoryx2"])]
    pub(crate) backend: Option<String>,
    /// Write the summary as JSON.
    #[arg(long, value_name = "PATH")]
    pub(crate) summary_json: Option<PathBuf>,
    /// Record every cycle: CSV, or MCAP if PATH ends in .mcap.
    #[arg(long, value_name = "PATH")]
    pub(crate) record: Option<PathBuf>,
    /// Start plant-sim as a child process on the same preset, --set overrides, service
    /// prefix and mode (with --backend iceoryx2), and stop it at the end.
    #[arg(long)]
    pub(crate) spawn_plant: bool,
    /// The plant-sim executable for --spawn-plant (default: next to this executable).
    #[arg(long, value_name = "PATH")]
    pub(crate) plant_sim: Option<PathBuf>,
    /// Raise the emergency stop on the service prefix (every controller and drive
    /// there goes to its safe output at once, latched) and exit.
    #[arg(long)]
    pub(crate) estop: bool,
    /// Log the run's progress (time, rate, overruns, wake-up max, max |e|) every this
    /// many seconds of wall time, on a thread of its own; 0: never.
    #[arg(long, value_name = "S", default_value_t = 5.0)]
    pub(crate) progress_s: f64,
    /// Write an embedded preset's TOML to stdout (to edit and pass with --config) and
    /// exit.
    #[arg(long, value_name = "NAME", value_parser = clap::builder::PossibleValuesParser::new(config::EMBEDDED.map(|(n, _)| n)))]
    pub(crate) print_preset: Option<String>,
    /// How long to wait for the drive to come up and answer the handshake (iceoryx2).
    #[arg(
        long,
        value_name = "S",
        default_value_t = 10.0,
        allow_negative_numbers = true
    )]
    pub(crate) startup_timeout_s: f64,
}

#[derive(Debug, thiserror::Error)]
pub(crate) enum AppError {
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
    pub(crate) fn ending(&self) -> EndingKind {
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

pub(crate) fn load(cli: &Cli) -> Result<config::tunable::Tunable, ConfigError> {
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

/// `--print-preset`: an embedded preset's TOML on stdout.
pub(crate) fn print_preset(name: &str) -> Result<EndingKind, AppError> {
    let text = config::EMBEDDED
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| *t)
        .unwrap_or_default();
    use std::io::Write as _;
    std::io::stdout()
        .write_all(text.as_bytes())
        .map_err(|e| AppError::Startup(format!("--print-preset: cannot write: {e}")))?;
    Ok(EndingKind::Completed)
}

/// The arguments checked against each other and the preset, before anything starts.
pub(crate) fn check(cli: &Cli, preset: &config::Preset) -> Result<(), AppError> {
    if !(cli.startup_timeout_s.is_finite()
        && cli.startup_timeout_s > 0.0
        && cli.startup_timeout_s <= 3600.0)
    {
        return Err(AppError::Startup(format!(
            "--startup-timeout-s {}: must be a finite number of seconds in (0, 3600]",
            cli.startup_timeout_s
        )));
    }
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
    #[cfg(not(feature = "iceoryx2"))]
    if cli.serve {
        return Err(AppError::Startup(
            "--serve needs the iceoryx2 feature (the command service)".into(),
        ));
    }
    if cli.spawn_plant && preset.runtime.backend != BackendKind::Iceoryx2 {
        return Err(AppError::Startup(
            "--spawn-plant needs --backend iceoryx2 (runtime.backend): the in-process \
             backend has the plant linked in"
                .into(),
        ));
    }
    Ok(())
}
