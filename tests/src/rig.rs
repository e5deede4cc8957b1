//! Test rigs for the backend conformance suite: a controller-side backend with a known
//! drive behind it, for each transport, and the means to restart that drive.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use hal::ipc::{ControllerEnd, DeviceEnd, IpcConfig, Pacing, ServeReport, ServeSettings};
use hal::{CommandMode, DeviceServer, DriveBackend, DriveDevice, InProcess};

/// Control period of the rigs, s.
pub const PERIOD_S: f64 = 0.001;

/// A drive whose feedback is exactly predictable: every axis integrates its output,
/// and reports the integral in millionths (`counts = round(1e6 · ∫u dt)`), wrapping.
#[derive(Debug, Clone, Default)]
pub struct Integrator {
    pub axes: usize,
    pub position: [f64; hal::MAX_AXES],
}

impl Integrator {
    pub fn new(axes: usize) -> Self {
        Self {
            axes,
            position: [0.0; hal::MAX_AXES],
        }
    }
}

impl DriveDevice for Integrator {
    fn axes(&self) -> usize {
        self.axes
    }

    fn mode(&self) -> CommandMode {
        CommandMode::Torque
    }

    fn advance(&mut self, output: &[f64], dt_s: f64) -> bool {
        for (x, u) in self.position.iter_mut().zip(output) {
            *x += u * dt_s;
        }
        false
    }

    fn sample(&mut self, counts: &mut [u32]) {
        for (c, x) in counts.iter_mut().zip(&self.position) {
            *c = (x * 1e6).round() as i64 as u32;
        }
    }
}

/// A backend with an [`Integrator`] drive behind it.
pub trait Rig {
    type Backend: DriveBackend;
    fn backend(&mut self) -> &mut Self::Backend;
    /// Replaces the drive by a fresh one at its initial state, as when a drive process
    /// is restarted. The controller side stays.
    fn restart_drive(&mut self);
    /// Axes of the drive.
    fn axes(&self) -> usize;
}

/// The in-process backend.
#[derive(Debug)]
pub struct InProcessRig {
    backend: InProcess<Integrator>,
    axes: usize,
}

impl InProcessRig {
    pub fn new(axes: usize) -> Self {
        Self {
            backend: InProcess::new(Integrator::new(axes), PERIOD_S),
            axes,
        }
    }
}

impl Rig for InProcessRig {
    type Backend = InProcess<Integrator>;

    fn backend(&mut self) -> &mut Self::Backend {
        &mut self.backend
    }

    fn restart_drive(&mut self) {
        self.backend = InProcess::new(Integrator::new(self.axes), PERIOD_S);
    }

    fn axes(&self) -> usize {
        self.axes
    }
}

/// A unique service prefix per test and process, so that tests run in parallel.
pub fn unique_prefix(test: &str) -> String {
    let mut p: String = test
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
        .take(28)
        .collect();
    p.push_str(&format!("-{}", std::process::id()));
    p
}

/// A drive serving on its own thread (the ipc ports live on the thread that opened
/// them).
#[derive(Debug)]
pub struct DriveThread {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<ServeReport>>,
}

impl DriveThread {
    /// Serves `device` on `config` in lockstep, or with the given settings.
    pub fn start<D: DriveDevice + Send + 'static>(
        config: &IpcConfig,
        device: D,
        settings: ServeSettings,
    ) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let config = config.clone();
        let handle = std::thread::spawn(move || {
            let mut end = DeviceEnd::open(&config).unwrap_or_else(|e| panic!("{e}"));
            let mut server = DeviceServer::new(device, PERIOD_S);
            end.serve(&mut server, &settings, &flag)
                .unwrap_or_else(|e| panic!("serve: {e}"))
        });
        Self {
            stop,
            handle: Some(handle),
        }
    }

    /// Stops serving, releases the drive's ports and returns what it did.
    pub fn stop(mut self) -> ServeReport {
        self.stop_inner()
    }

    fn stop_inner(&mut self) -> ServeReport {
        self.stop.store(true, Ordering::Relaxed);
        match self.handle.take() {
            Some(h) => h.join().expect("drive thread"),
            None => ServeReport::default(),
        }
    }
}

impl Drop for DriveThread {
    fn drop(&mut self) {
        if self.handle.is_some() {
            self.stop_inner();
        }
    }
}

/// The iceoryx2 backend with its drive on a thread of this process.
#[derive(Debug)]
pub struct IpcRig {
    // The controller end first: dropped before the drive.
    backend: ControllerEnd,
    drive: Option<DriveThread>,
    config: IpcConfig,
    axes: usize,
}

/// Exchange and start-up timeouts of the rigs: generous, a loaded CI machine may
/// deschedule a thread for a while; a test that expects a timeout sets its own.
pub const RIG_TIMEOUT: Duration = Duration::from_secs(10);

impl IpcRig {
    pub fn new(test: &str, axes: usize) -> Self {
        let config = IpcConfig::new(&unique_prefix(test));
        let drive = DriveThread::start(
            &config,
            Integrator::new(axes),
            ServeSettings::new(Pacing::Lockstep, None),
        );
        let backend = ControllerEnd::open(&config, axes, RIG_TIMEOUT, RIG_TIMEOUT)
            .unwrap_or_else(|e| panic!("{e}"));
        backend
            .wait_for_drive(|| true)
            .unwrap_or_else(|e| panic!("{e}"));
        Self {
            backend,
            drive: Some(drive),
            config,
            axes,
        }
    }

    pub fn config(&self) -> &IpcConfig {
        &self.config
    }

    /// Stops the drive (its ports are released) and returns what it served.
    pub fn stop_drive(&mut self) -> ServeReport {
        self.drive.take().map(DriveThread::stop).unwrap_or_default()
    }
}

impl Rig for IpcRig {
    type Backend = ControllerEnd;

    fn backend(&mut self) -> &mut Self::Backend {
        &mut self.backend
    }

    fn restart_drive(&mut self) {
        self.stop_drive();
        self.drive = Some(DriveThread::start(
            &self.config,
            Integrator::new(self.axes),
            ServeSettings::new(Pacing::Lockstep, None),
        ));
        self.backend
            .wait_for_drive(|| true)
            .unwrap_or_else(|e| panic!("{e}"));
    }

    fn axes(&self) -> usize {
        self.axes
    }
}

/// Files of iceoryx2 whose name contains `needle` (an iceoryx2 file prefix): in
/// `/dev/shm` and, recursively, in iceoryx2's root directory.
pub fn shm_files(needle: &str) -> Vec<String> {
    fn walk(dir: &std::path::Path, needle: &str, found: &mut Vec<String>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let path = e.path();
            if e.file_name().to_string_lossy().contains(needle) {
                found.push(path.display().to_string());
            }
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                walk(&path, needle, found);
            }
        }
    }
    let mut found = Vec::new();
    walk(std::path::Path::new("/dev/shm"), needle, &mut found);
    walk(std::path::Path::new("/tmp/iceoryx2"), needle, &mut found);
    found
}
