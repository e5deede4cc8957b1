//! The `ecat-drive` binary: brings the preset's EtherCAT bus up to OP and serves its
//! CiA 402 axes on the HAL's shared-memory channels until stopped, exactly as plant-sim
//! serves a simulated plant. The controller cannot tell them apart but by the identity
//! in the handshake.
//!
//! ```text
//! ecat-drive [--config PRESET.toml | --preset NAME] [--set KEY=VALUE]...
//!            [--watchdog-ms MS] [--wake-early-us US] [--spin-us US]
//! ```
//!
//! Start-up refuses, naming the key or the SubDevice: a preset without `[ethercat]`, an
//! interface that does not exist, no raw-socket permission, a SubDevice missing at its
//! bus position or with another identity, a mapping the drive refuses, a bus that does
//! not reach OP. Ctrl-C or SIGTERM stops it: every axis is disabled, the services are
//! released, and it exits 0.

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use clap::Parser;
use config::ConfigError;
use config::runtime::Mode;
use ecat_drive::bus::Bus;
use ecat_drive::device::EthercatDrive;
use hal::ipc::Answer;
use hal::ipc::process::{ProcessError, ProcessSettings, serve_process};
use hal::{DriveServer, Identity};

/// Serves a preset's EtherCAT CiA 402 axes on the HAL channels (iceoryx2 shared memory).
#[derive(Debug, Parser)]
#[command(version = env!("TDC_VERSION"), about)]
struct Cli {
    #[command(flatten)]
    preset: config::cli::PresetArgs,
    #[command(flatten)]
    serving: config::cli::DriveProcessArgs,
}

#[derive(Debug, thiserror::Error)]
enum AppError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(
        "preset {0}: it has no [ethercat] section, so there is no bus to serve \
         (--preset ecat-motor has one; docs/ethercat.md describes it; plant-sim serves \
         simulated plants)"
    )]
    NoBus(String),
    #[error("{0}")]
    Arg(String),
    #[error("the EtherCAT bus: {0}")]
    Bus(String),
    #[error(transparent)]
    Drive(#[from] hal::handshake::ConfigInvalid),
    #[error(transparent)]
    Serve(#[from] ProcessError),
    #[error("cannot install the Ctrl-C handler: {0}")]
    Signal(#[from] ctrlc::Error),
}

fn run(cli: &Cli, stop: &AtomicBool) -> Result<(), AppError> {
    let preset = cli.preset.load(&[])?;
    let Some(params) = preset.ethercat else {
        return Err(AppError::NoBus(preset.name().to_owned()));
    };
    let realtime = preset.runtime.mode == Mode::Realtime;
    if !realtime {
        return Err(AppError::Arg(format!(
            "preset {}: runtime.mode = \"lockstep\": ecat-drive serves real drives, in real \
             time (in lockstep time passes only with commands; a motor's does not)",
            preset.name()
        )));
    }
    let watchdog = cli.serving.watchdog_s(&preset).map_err(AppError::Arg)?;
    if watchdog.is_none() {
        return Err(AppError::Arg(
            "the drive watchdog is off (--watchdog-ms 0 or runtime.watchdog_ms = 0): \
             ecat-drive needs one, or a controller that stops would leave the motor at \
             its last torque"
                .into(),
        ));
    }
    let axes = preset.drive.axes;
    let names: Vec<&str> = preset.drive.axis[..axes].iter().map(|a| a.name()).collect();
    let bus = Bus::start(&params, axes, &names).map_err(AppError::Bus)?;
    let first = bus
        .found()
        .first()
        .map_or("?", |f| f.name.as_str())
        .to_owned();
    tracing::info!(
        interface = params.interface(),
        axes,
        subdevices = bus.found().len(),
        "bus in OP"
    );
    let device = EthercatDrive::new(bus, axes, params.max_lost_frames);
    let server = DriveServer::new(
        device,
        preset.drive_config(),
        Identity::new(&format!("ecat-drive {first}"), env!("CARGO_PKG_VERSION")),
        watchdog.map(|w| (w * 1e9).round() as u64),
    )?;
    let process = ProcessSettings::new(
        preset.runtime.service_prefix(),
        realtime.then(|| preset.runtime.rt_settings()),
        Duration::from_micros(cli.serving.spin_us),
        Duration::from_micros(cli.serving.wake_early_us),
        preset.name(),
        watchdog,
    );
    serve_process(server, &process, stop, &mut |_| Answer::Send)?;
    Ok(())
}

fn main() -> ExitCode {
    // ethercrab's own log is off by default: it logs from the cycle (a late reply, for
    // one), which would format and write on the real-time thread. The wire counts
    // what it would say (see the end-of-run line); RUST_LOG=info,ethercrab=debug shows it.
    if let Err(e) = config::cli::init_logging("info,ethercrab=off") {
        eprintln!("ecat-drive: error: {e}");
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
            eprintln!("ecat-drive: error: {e}");
            ExitCode::FAILURE
        }
    }
}
