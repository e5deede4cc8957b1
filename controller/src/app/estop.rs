//! The emergency stop: SIGUSR1, over iceoryx2 the prefix's e-stop event, and the
//! operator's socket (`api::operator`, which also takes the operator's stop) raise a
//! flag the loop reads every cycle; `--estop` raises the prefix's.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use config::Preset;
use controller::report::EndingKind;

use crate::AppError;

/// The flag and, over iceoryx2, the watcher that raises it (kept while the run lasts).
#[derive(Debug)]
pub(crate) struct Estop {
    pub flag: Arc<AtomicBool>,
    #[cfg(feature = "iceoryx2")]
    pub _watcher: Option<hal::ipc::estop::EstopWatcher>,
    /// The operator's socket, wherever other processes reach this controller.
    pub _operator: Option<api::operator::OperatorSocket>,
}

pub(crate) fn arm(preset: &Preset, serve: bool, stop: &Arc<AtomicBool>) -> Result<Estop, AppError> {
    let estop = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGUSR1, Arc::clone(&estop))
        .map_err(|e| AppError::Startup(format!("cannot install the SIGUSR1 handler: {e}")))?;
    #[cfg(feature = "iceoryx2")]
    let _watcher = if preset.runtime.backend == config::runtime::BackendKind::Iceoryx2 {
        Some(
            hal::ipc::estop::EstopWatcher::start(
                &hal::ipc::IpcConfig::new(preset.runtime.service_prefix()),
                Arc::clone(&estop),
            )
            .map_err(|e| AppError::Startup(e.to_string()))?,
        )
    } else {
        None
    };
    // The operator's stop and e-stop, on a path no other user can take away.
    let _operator = if serve || preset.runtime.backend == config::runtime::BackendKind::Iceoryx2 {
        let op = api::operator::OperatorSocket::serve(
            &api::operator::runtime_dir(),
            preset.runtime.service_prefix(),
            Arc::clone(stop),
            Arc::clone(&estop),
        )
        .map_err(|e| AppError::Startup(format!("the operator socket: {e}")))?;
        tracing::info!(path = %op.path().display(), "operator stop and e-stop");
        Some(op)
    } else {
        None
    };
    Ok(Estop {
        flag: estop,
        #[cfg(feature = "iceoryx2")]
        _watcher,
        _operator,
    })
}

/// `--estop`: raises the prefix's emergency stop and exits.
pub(crate) fn raise_estop(preset: &Preset) -> Result<EndingKind, AppError> {
    #[cfg(feature = "iceoryx2")]
    {
        let prefix = preset.runtime.service_prefix();
        // Over the e-stop event and over the operator's socket: raised if either takes it.
        let event = hal::ipc::estop::raise(&hal::ipc::IpcConfig::new(prefix));
        let socket = api::operator::send(
            &api::operator::runtime_dir(),
            prefix,
            api::operator::Request::Estop,
        );
        match (event, socket) {
            (Err(e), Err(s)) => Err(AppError::Startup(format!(
                "the emergency stop reached nothing on {prefix}: the event: {e}; the \
                 operator's socket: {s}"
            ))),
            (event, socket) => {
                tracing::warn!(
                    service_prefix = prefix,
                    watchers = event.as_ref().map_or(0, |n| *n),
                    operator_socket = socket.is_ok(),
                    "emergency stop raised"
                );
                Ok(EndingKind::Completed)
            }
        }
    }
    #[cfg(not(feature = "iceoryx2"))]
    {
        let _ = preset;
        Err(AppError::Startup(
            "--estop: this build has no shared-memory transport".into(),
        ))
    }
}
