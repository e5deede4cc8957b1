//! The `plant-sim` binary: serves a preset's simulated plant on the HAL's shared-memory
//! channels until stopped, exactly as a drive-I/O process would serve real drives.
//!
//! ```text
//! plant-sim [--config PRESET.toml | --preset NAME] [--set KEY=VALUE]...
//!           [--service-prefix P] [--mode lockstep|realtime] [--watchdog-ms MS]
//! ```
//!
//! Everything that comes from outside is validated: the preset and its overrides by
//! `config::load` (the same rules as the controller's), every command by
//! `hal::DeviceServer` (a malformed one is answered with the safe output and a fault).
//! Ctrl-C or SIGTERM stops it: it releases its services and exits 0.

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use clap::Parser;
use config::ConfigError;
use config::runtime::Mode;
use hal::DeviceServer;
use hal::ipc::{DeviceEnd, IpcConfig, IpcError, Pacing, ServeSettings};
use plant_sim::SimPlant;

/// Serves a preset's simulated plant on the HAL channels (iceoryx2 shared memory).
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    #[command(flatten)]
    preset: config::cli::PresetArgs,
    /// Watchdog: with no fresh command for this long while enabled, hold the safe
    /// output and report the watchdog fault. 0 disables it. Default: the preset's
    /// runtime.watchdog_ms (50 ms) in real time, none in lockstep (where time passes
    /// only with commands).
    #[arg(long, value_name = "MS")]
    watchdog_ms: Option<f64>,
    /// Busy-poll this long for the next command before blocking, µs.
    #[arg(long, value_name = "US", default_value_t = 100)]
    spin_us: u64,
}

#[derive(Debug, thiserror::Error)]
enum AppError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("preset {0}: its plant model cannot be simulated")]
    Unsupported(String),
    #[error("--watchdog-ms {0}: must be a finite number of ms, 0 to 60000")]
    Watchdog(f64),
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error("serving stopped: {0}")]
    Serve(hal::HalError),
    #[error(transparent)]
    Rt(#[from] hal::rt::RtError),
    #[error("cannot install the Ctrl-C handler: {0}")]
    Signal(#[from] ctrlc::Error),
}

fn run(cli: &Cli, stop: &AtomicBool) -> Result<(), AppError> {
    let preset = cli.preset.load(&[])?;

    let realtime = preset.runtime.mode == Mode::Realtime;
    let watchdog = match cli.watchdog_ms {
        Some(ms) if !(ms.is_finite() && (0.0..=60_000.0).contains(&ms)) => {
            return Err(AppError::Watchdog(ms));
        }
        Some(0.0) => None,
        Some(ms) => Some(Duration::from_secs_f64(ms / 1000.0)),
        None if realtime => preset.runtime.watchdog_s.map(Duration::from_secs_f64),
        None => None,
    };
    let plant =
        SimPlant::from_preset(&preset).map_err(|_| AppError::Unsupported(preset.name().into()))?;
    let mut server = DeviceServer::new(plant, preset.controller.period_s);
    let ipc = IpcConfig {
        service_prefix: preset.runtime.service_prefix().to_owned(),
        spin: Duration::from_micros(cli.spin_us),
    };
    let mut end = DeviceEnd::open(&ipc)?;
    // In real time the drive side needs the same scheduling as the controller's loop:
    // this thread serves, so it gets the preset's [runtime] settings, checked.
    let _rt_guard = if realtime {
        let (preflight, guard) = hal::rt::apply(&preset.runtime.rt_settings())?;
        hal::rt::log_preflight(&preflight);
        Some(guard)
    } else {
        None
    };
    let pacing = if realtime {
        Pacing::Realtime
    } else {
        Pacing::Lockstep
    };
    tracing::info!(
        preset = preset.name(),
        service_prefix = end.service_prefix(),
        mode = if realtime { "realtime" } else { "lockstep" },
        watchdog_ms = watchdog.map(|w| w.as_secs_f64() * 1e3),
        "serving"
    );
    let report = end
        .serve(&mut server, &ServeSettings::new(pacing, watchdog), stop)
        .map_err(AppError::Serve)?;
    drop(end);
    tracing::info!(
        commands = report.commands,
        sessions = report.sessions,
        watchdog_trips = report.watchdog_trips,
        simulated_s = server.device().time_s(),
        "stopped: services released"
    );
    Ok(())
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
