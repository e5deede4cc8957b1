//! The run's outputs, created before anything runs (an unwritable path is a start-up
//! error, and no two outputs may be one file): the summary file, the progress reporter
//! and the recorder with its metadata.

use std::sync::Arc;
use std::sync::atomic::AtomicU64;

use config::Preset;
use config::tunable::Tunable;
use controller::progress::{Progress, Reporter};
use controller::recorder::{Layout, Overflow, RecordFile, RecordSink, Recorder};

use crate::{AppError, Cli};

/// What the run writes to, beside the loop.
#[derive(Debug)]
pub(crate) struct Outputs {
    pub summary_file: Option<std::fs::File>,
    /// Live figures every few seconds, logged off the loop.
    pub progress: Arc<Progress>,
    pub _reporter: Option<Reporter>,
    /// The wall clock at the loop's t = 0, for the MCAP log times.
    pub epoch_ns: Arc<AtomicU64>,
    pub sink: Option<RecordSink>,
    pub recorder: Option<Recorder>,
}

impl Outputs {
    pub(crate) fn create(
        cli: &Cli,
        tunable: &Tunable,
        preset: &Preset,
        backend_name: &str,
    ) -> Result<Self, AppError> {
        let preset = *preset;
        let realtime = preset.runtime.mode == config::runtime::Mode::Realtime;
        let serve = cli.serve;
        // A FIFO, a socket or a directory is refused at once (the open would block past
        // every signal but SIGKILL).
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
        let progress = Arc::new(Progress::default());
        let _reporter = if cli.progress_s > 0.0 {
            let (unit, scale) = controller::cycle::display_unit(&preset);
            let finite =
                (!serve && cli.trajectory.is_none()).then_some(preset.controller.duration_s);
            Some(
                Reporter::start(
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
        let epoch_ns = Arc::new(AtomicU64::new(0));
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
                let (s, r) =
                    Recorder::start_on(file, layout, preset.runtime.record_queue, overflow)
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
        Ok(Self {
            summary_file,
            progress,
            _reporter,
            epoch_ns,
            sink,
            recorder,
        })
    }
}
