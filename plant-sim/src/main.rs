//! The `plant-sim` binary: serves a preset's simulated plant on the HAL's shared-memory
//! channels until stopped, exactly as a drive-I/O process would serve real drives.
//!
//! ```text
//! plant-sim [--config PRESET.toml | --preset NAME] [--set KEY=VALUE]...
//!           [--service-prefix P] [--mode lockstep|realtime] [--watchdog-ms MS]
//!           [--device sim|mock [--mock-gain G] [--mock-lag-ms MS]]
//! ```
//!
//! Everything that comes from outside is validated: the preset and its overrides by
//! `config::load` (the same rules as the controller's), every handshake and command by
//! `hal::DriveServer` (a controller whose drive configuration differs is refused, naming
//! the field; a malformed command is answered with the safe output and a fault).
//! `--device mock` serves `hal::MockDrive` (no physics) on the preset's drive
//! configuration instead of the simulated plant. The drive's lifecycle (`configure`,
//! `activate`, `deactivate`, `safe stop`, `error`, `shutdown`) is logged by a logger
//! thread, never by the serving thread. Ctrl-C or SIGTERM stops it: it shuts the device
//! down, releases its services and exits 0.

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use clap::Parser;
use config::ConfigError;
use config::runtime::Mode;
use hal::ipc::Answer;
use hal::ipc::process::{ProcessError, ProcessSettings, serve_process};
use hal::{DriveDevice, DriveServer, MockDrive, MockSettings};
use plant_sim::SimPlant;

/// Serves a preset's simulated plant on the HAL channels (iceoryx2 shared memory).
#[derive(Debug, Parser)]
#[command(version = env!("TDC_VERSION"), about)]
struct Cli {
    #[command(flatten)]
    preset: config::cli::PresetArgs,
    #[command(flatten)]
    serving: config::cli::DriveProcessArgs,
    /// What serves: the preset's simulated plant, or a mock drive (no physics).
    #[arg(long, value_parser = ["sim", "mock"], default_value = "sim")]
    device: String,
    /// Mock drive: position (rad or m) per command unit at steady state.
    #[arg(
        long,
        value_name = "G",
        default_value_t = 0.01,
        allow_negative_numbers = true
    )]
    mock_gain: f64,
    /// Mock drive: time constant of the lag, ms (0: none).
    #[arg(
        long,
        value_name = "MS",
        default_value_t = 10.0,
        allow_negative_numbers = true
    )]
    mock_lag_ms: f64,
}

#[derive(Debug, thiserror::Error)]
enum AppError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("preset {0}: its plant model cannot be simulated")]
    Unsupported(String),
    #[error("{0}")]
    Arg(String),
    #[error(transparent)]
    Drive(#[from] hal::handshake::ConfigInvalid),
    #[error(transparent)]
    Serve(#[from] ProcessError),
    #[error("cannot install the Ctrl-C handler: {0}")]
    Signal(#[from] ctrlc::Error),
}

fn run(cli: &Cli, stop: &AtomicBool) -> Result<(), AppError> {
    let preset = cli.preset.load(&[])?;

    let realtime = preset.runtime.mode == Mode::Realtime;
    let watchdog = cli.serving.watchdog_s(&preset).map_err(AppError::Arg)?;
    let process = ProcessSettings::new(
        preset.runtime.service_prefix(),
        realtime.then(|| preset.runtime.rt_settings()),
        Duration::from_micros(cli.serving.spin_us),
        Duration::from_micros(cli.serving.wake_early_us),
        preset.name(),
        watchdog,
    );
    match cli.device.as_str() {
        "mock" => {
            if !(cli.mock_gain.is_finite() && cli.mock_gain != 0.0 && cli.mock_gain.abs() < 1e6) {
                return Err(AppError::Arg(format!(
                    "--mock-gain {}: must be a finite non-zero number below 1e6 in magnitude",
                    cli.mock_gain
                )));
            }
            if !(cli.mock_lag_ms.is_finite() && (0.0..=60_000.0).contains(&cli.mock_lag_ms)) {
                return Err(AppError::Arg(format!(
                    "--mock-lag-ms {}: must be a finite number of ms, 0 to 60000",
                    cli.mock_lag_ms
                )));
            }
            let mock = MockDrive::new(MockSettings {
                gain: cli.mock_gain,
                lag_s: cli.mock_lag_ms / 1000.0,
            });
            let server = DriveServer::new(
                mock,
                preset.drive_config(),
                hal::Identity::new("plant-sim mock", env!("CARGO_PKG_VERSION")),
                watchdog.map(|w| (w * 1e9).round() as u64),
            )?;
            serve(&preset, server, &process, stop)
        }
        _ => {
            let server = SimPlant::server(&preset, watchdog).map_err(|e| match e {
                plant_sim::SimError::Unsupported => AppError::Unsupported(preset.name().into()),
                plant_sim::SimError::Config(c) => AppError::Drive(c),
            })?;
            serve(&preset, server, &process, stop)
        }
    }
}

fn serve<D: DriveDevice>(
    preset: &config::Preset,
    server: DriveServer<D>,
    process: &ProcessSettings,
    stop: &AtomicBool,
) -> Result<(), AppError> {
    // The preset's transport faults (drills): answers withheld, delayed, or the
    // process killed, on the drive's clock.
    let drills = plant_sim::TransportFaults::from_preset(preset);
    if drills.any() {
        tracing::warn!("fault drill: the preset schedules transport faults (plant.fault)");
    }
    serve_process(server, process, stop, &mut |command| {
        match drills.answer(command.stamp_ns) {
            plant_sim::Drill::Send => Answer::Send,
            plant_sim::Drill::Withhold => Answer::Withhold,
            plant_sim::Drill::Delay(ns) => Answer::Delay(ns),
            plant_sim::Drill::Kill => {
                // A drive that dies mid-run: nothing is shut down or released.
                let _ = signal_hook::low_level::raise(signal_hook::consts::SIGKILL);
                Answer::Withhold
            }
        }
    })?;
    Ok(())
}

fn main() -> ExitCode {
    if let Err(e) = config::cli::init_logging("info") {
        eprintln!("plant-sim: error: {e}");
        return ExitCode::from(2);
    }
    let cli: Cli = config::cli::parse();
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    let result = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed))
        .map_err(AppError::from)
        .and_then(|()| run(&cli, &stop));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("plant-sim: error: {e}");
            ExitCode::FAILURE
        }
    }
}
