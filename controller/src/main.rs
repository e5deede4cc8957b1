//! The `controller` binary: loads a preset, connects a backend, runs the cycle, reports.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use config::{ConfigError, Preset, Source};
use controller::NoClock;
use controller::cycle::Controller;
use controller::recorder::{Layout, Overflow, Recorder};
use controller::report::{RecordingSummary, Summary};
use hal::InProcess;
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
    Run(#[from] controller::RunError),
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
    if let Some(law) = &cli.law {
        overrides.push(format!("controller.law=\"{law}\""));
    }
    if let Some(d) = cli.duration_s {
        overrides.push(format!("controller.duration_s={d:?}"));
    }
    overrides.extend(cli.set.iter().cloned());
    config::load(&source, &overrides)
}

fn run(cli: &Cli) -> Result<Summary, AppError> {
    let preset = load(cli)?;
    let plant = SimPlant::from_preset(&preset).map_err(|_| {
        AppError::Startup(format!(
            "plant model of preset {} cannot be simulated",
            preset.name()
        ))
    })?;
    let backend = InProcess::new(plant, preset.controller.period_s);
    let mut ctl = Controller::new(&preset, backend);

    let recorder = match &cli.record {
        Some(path) => {
            let layout = Layout {
                axis_names: (0..preset.axes())
                    .map(|i| preset.drive.axis[i].name().to_owned())
                    .collect(),
                timing: false,
            };
            Some(
                Recorder::start(path, layout, 1 << 14, Overflow::Wait).map_err(|e| {
                    AppError::Startup(format!("{}: cannot create recording: {e}", path.display()))
                })?,
            )
        }
        None => None,
    };
    let (mut sink, recorder) = match recorder {
        Some((s, r)) => (Some(s), Some(r)),
        None => (None, None),
    };

    let cycles = (preset.controller.duration_s / preset.controller.period_s).round() as u64;
    tracing::info!(
        plant = preset.name(),
        law = preset.controller.law.name(),
        cycles,
        "starting in-process run"
    );
    ctl.start()?;
    let mut result = Ok(());
    for _ in 0..cycles {
        match ctl.cycle(&NoClock) {
            Ok(rec) => {
                if let Some(s) = sink.as_mut() {
                    s.push(&rec);
                }
            }
            Err(e) => {
                result = Err(e);
                break;
            }
        }
    }
    if let Err(e) = ctl.stop() {
        tracing::warn!("disabling command failed: {e}");
    }
    let mut summary = Summary::new(&preset, "in-process", ctl.stats());
    if let (Some(sink), Some(recorder)) = (sink, recorder) {
        let lost = sink.lost();
        drop(sink);
        let path = recorder.path().display().to_string();
        let report = recorder
            .finish()
            .map_err(|e| AppError::Startup(format!("{path}: recording failed: {e}")))?;
        summary.recording = Some(RecordingSummary {
            path,
            rows: report.rows,
            lost,
        });
    }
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
    result?;
    Ok(summary)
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
    match run(&cli) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e}");
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
