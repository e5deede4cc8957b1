//! The composition root's one choice: which backend answers. The in-process backend
//! links `plant-sim` in; the iceoryx2 backend finds a drive in another process.

use std::time::Duration;

use config::Preset;
use config::runtime::{BackendKind, Mode};
use hal::{DriveBackend, InProcess};
use plant_sim::SimPlant;

use crate::AppError;

/// Opened on the loop thread that uses it: iceoryx2's ports are not `Send`.
pub(crate) type Backend = Box<dyn DriveBackend>;

pub(crate) fn backend_name(kind: BackendKind) -> &'static str {
    match kind {
        BackendKind::InProcess => "in-process",
        BackendKind::Iceoryx2 => "iceoryx2",
    }
}

/// Opens the configured backend; for a drive in another process, waits until it is
/// there (`keep_waiting` returning false gives up early, e.g. on Ctrl-C).
pub(crate) fn open_backend(
    preset: &Preset,
    startup_timeout: Duration,
    keep_waiting: &mut dyn FnMut() -> Result<(), AppError>,
) -> Result<Backend, AppError> {
    match preset.runtime.backend {
        BackendKind::InProcess => {
            // The simulated drive's watchdog in real time, on the same rule as
            // plant-sim's: a stall of the loop longer than it ends in the safe output,
            // as with a real drive.
            let watchdog = match preset.runtime.mode {
                Mode::Realtime => preset.runtime.watchdog_s,
                Mode::Lockstep => None,
            };
            let server = SimPlant::server(preset, watchdog).map_err(|e| {
                AppError::Startup(format!("preset {}: simulated drive: {e}", preset.name()))
            })?;
            Ok(Box::new(InProcess::new(server)))
        }
        #[cfg(feature = "iceoryx2")]
        BackendKind::Iceoryx2 => {
            use hal::ipc::{ControllerEnd, IpcConfig};
            let end = ControllerEnd::open(
                &IpcConfig::new(preset.runtime.service_prefix()),
                // In real time a missing answer is a fault within a few periods.
                Duration::from_secs_f64(match preset.runtime.mode {
                    Mode::Realtime => preset.runtime.feedback_deadline_s,
                    Mode::Lockstep => preset.runtime.exchange_timeout_s,
                }),
                startup_timeout,
            )
            .map_err(|e| AppError::Startup(e.to_string()))?;
            let mut aborted = None;
            let waited = end.wait_for_drive(|| match keep_waiting() {
                Ok(()) => true,
                Err(e) => {
                    aborted = Some(e);
                    false
                }
            });
            if let Some(e) = aborted {
                return Err(e);
            }
            waited.map_err(|e| AppError::Startup(e.to_string()))?;
            // Start-up, before the loop: the one line that says the pair has met.
            tracing::info!(service_prefix = end.service_prefix(), "drive connected");
            Ok(Box::new(end))
        }
        #[cfg(not(feature = "iceoryx2"))]
        BackendKind::Iceoryx2 => {
            let _ = (startup_timeout, keep_waiting);
            Err(AppError::Startup(
                "runtime.backend = \"iceoryx2\": this build has no shared-memory backend \
                 (build the controller with its default feature `iceoryx2`)"
                    .into(),
            ))
        }
    }
}
