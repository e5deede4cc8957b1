//! The emergency stop: SIGUSR1, and over iceoryx2 the prefix's e-stop event, raise a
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
}

pub(crate) fn arm(preset: &Preset) -> Result<Estop, AppError> {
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
    #[cfg(not(feature = "iceoryx2"))]
    let _ = preset;
    Ok(Estop {
        flag: estop,
        #[cfg(feature = "iceoryx2")]
        _watcher,
    })
}

/// `--estop`: raises the prefix's emergency stop and exits.
pub(crate) fn raise_estop(preset: &Preset) -> Result<EndingKind, AppError> {
    #[cfg(feature = "iceoryx2")]
    {
        let prefix = preset.runtime.service_prefix();
        let n = hal::ipc::estop::raise(&hal::ipc::IpcConfig::new(prefix))
            .map_err(|e| AppError::Startup(e.to_string()))?;
        tracing::warn!(
            service_prefix = prefix,
            watchers = n,
            "emergency stop raised"
        );
        Ok(EndingKind::Completed)
    }
    #[cfg(not(feature = "iceoryx2"))]
    {
        let _ = preset;
        Err(AppError::Startup(
            "--estop: this build has no shared-memory transport".into(),
        ))
    }
}
