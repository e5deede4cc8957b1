//! The `controller` binary: loads a preset, connects a backend, runs the loop on its own
//! thread, reports.
//!
//! With `--backend iceoryx2` the drive is another process on shared memory (`plant-sim`
//! or a drive-I/O process) found by its service prefix; `--spawn-plant` starts
//! `plant-sim` as a child on the same preset, waits for it, and stops and reaps it at
//! the end. The parts: [`app::cli`] (arguments, errors), [`app::input`] (the
//! trajectory file), [`app::outputs`] (summary, progress, recorder), [`app::estop`],
//! [`app::control`] (the loop thread, session after session), [`app::ending`] (the
//! summary and the exit code).

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use config::runtime::{Mode, Overrun};
use controller::report::EndingKind;
use controller::rt;
use controller::runtime::{OverrunPolicy, Pacing};

mod app;

use app::backend::backend_name;
use app::child::PlantChild;
pub(crate) use app::cli::{AppError, Cli};

fn run(cli: &Cli, stop: Arc<AtomicBool>) -> Result<EndingKind, AppError> {
    if let Some(name) = &cli.print_preset {
        return app::cli::print_preset(name);
    }
    let tunable = app::cli::load(cli)?;
    let preset = *tunable.preset();
    if cli.estop {
        return app::estop::raise_estop(&preset);
    }
    let backend_name = backend_name(preset.runtime.backend);
    app::cli::check(cli, &preset)?;
    let plant = if cli.spawn_plant {
        Some(PlantChild::spawn(cli, &preset)?)
    } else {
        None
    };
    let realtime = preset.runtime.mode == Mode::Realtime;
    let pacing = if realtime {
        let overrun = match preset.runtime.overrun {
            Overrun::Skip => OverrunPolicy::Skip,
            Overrun::Stop => OverrunPolicy::Stop,
        };
        let period_ns = (preset.controller.period_s * 1e9).round() as u64;
        Pacing::Realtime { period_ns, overrun }
    } else {
        Pacing::Lockstep
    };
    let waypoints = app::input::trajectory(cli, &preset)?;
    let waypoints_for_summary = waypoints.as_ref().map(|(p, w)| (p.clone(), w.len()));
    let mut outputs = app::outputs::Outputs::create(cli, &tunable, &preset, backend_name)?;
    let cycles = (preset.controller.duration_s / preset.controller.period_s).round() as u64;
    tracing::info!(
        plant = preset.name(),
        law = preset.controller.law.name(),
        backend = backend_name,
        mode = if realtime { "realtime" } else { "lockstep" },
        cycles,
        "starting"
    );
    let estop = app::estop::arm(&preset, cli.serve, &stop)?;
    // The loop thread applies its real-time settings and hands the preflight back over a
    // channel; everything a person reads is logged here, never on the loop thread.
    let (preflight_tx, preflight_rx) = std::sync::mpsc::channel();
    let job = app::control::Job {
        preset,
        tunable: tunable.clone(),
        serve: cli.serve,
        cycles,
        pacing,
        rt_settings: realtime.then(|| preset.runtime.rt_settings()),
        startup_timeout: Duration::from_secs_f64(cli.startup_timeout_s),
        waypoints,
        child: plant.as_ref().map(|p| Arc::clone(&p.child)),
        stop: Arc::clone(&stop),
        estop: Arc::clone(&estop.flag),
        progress: Arc::clone(&outputs.progress),
        epoch_ns: Arc::clone(&outputs.epoch_ns),
        sink: outputs.sink.take(),
        preflight: preflight_tx,
    };
    let loop_thread = std::thread::Builder::new()
        .name("control-loop".into())
        .stack_size(16 << 20)
        .spawn(move || app::control::control_loop(job))
        .map_err(|e| AppError::Startup(format!("cannot start the control thread: {e}")))?;
    if let Ok(preflight) = preflight_rx.recv() {
        match preflight {
            Ok(p) => rt::log_preflight(&p),
            Err(e) => {
                let _ = loop_thread.join();
                return Err(e.into());
            }
        }
    }
    let result = loop_thread
        .join()
        .map_err(|_| AppError::Startup("control thread panicked".into()))??;
    // The drive is disabled and the loop's end of the services released: stop the child.
    drop(plant);
    app::ending::finish(
        result,
        app::ending::Report {
            preset: &preset,
            backend_name,
            realtime,
            waypoints: waypoints_for_summary,
            recorder: outputs.recorder.take(),
            summary_file: outputs.summary_file.take(),
            summary_path: cli.summary_json.as_deref(),
        },
    )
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
