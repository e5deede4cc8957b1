//! The run's ending: the supervisor's transitions logged, the summary (tracking,
//! supervisor, service, trajectory, timing, recording, trip) printed and written, and
//! the ending mapped to the process's result (and so its exit code).

use std::path::PathBuf;

use config::Preset;
use controller::recorder::Recorder;
use controller::report::{EndingKind, RecordingSummary, Summary, SupervisorSummary, TripSummary};
use controller::runtime::Ending;

use crate::AppError;
use crate::app::control::LoopResult;

/// What the ending reports on, beside the loop's result.
#[derive(Debug)]
pub(crate) struct Report<'a> {
    pub preset: &'a Preset,
    pub backend_name: &'static str,
    pub realtime: bool,
    /// The trajectory file and its waypoints' count.
    pub waypoints: Option<(PathBuf, usize)>,
    pub recorder: Option<Recorder>,
    pub summary_file: Option<std::fs::File>,
    pub summary_path: Option<&'a std::path::Path>,
}

/// Reports the run and maps its ending.
pub(crate) fn finish(result: LoopResult, report: Report<'_>) -> Result<EndingKind, AppError> {
    let Report {
        preset,
        backend_name,
        realtime,
        waypoints,
        recorder,
        summary_file,
        summary_path,
    } = report;
    let preset = *preset;
    let waypoints_for_summary = waypoints;
    let LoopResult {
        stats,
        sink,
        timing,
        ending,
        stop_error,
        supervisor,
        goal,
        service,
    } = result;
    let (summary, ending, recording_error) = {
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
                    Some(_) => {
                        controller::recorder::whole_rows_on_disk(recorder_path).unwrap_or(pushed)
                    }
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
    };
    #[allow(clippy::print_stdout)]
    {
        print!("{}", summary.table(&preset));
    }
    if let (Some(mut file), Some(path)) = (summary_file, summary_path) {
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
