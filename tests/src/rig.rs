//! Rigs for the backend conformance suite (`hal::conformance`): a controller-side
//! backend with a probed drive behind it, for each transport, and the means to restart
//! that drive.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use hal::conformance::{Probe, ProbeHandle, Rig, rig_config, rig_identity};
use hal::ipc::{ControllerEnd, DeviceEnd, IpcConfig, Pacing, ServeReport, ServeSettings};
use hal::{DriveConfig, DriveDevice, DriveServer, InProcess};

pub use hal::conformance::Integrator;

/// A device constructor: the rigs make a fresh one at every restart.
pub type Make<D> = fn() -> D;

fn server<D: DriveDevice>(
    device: D,
    axes: usize,
    watchdog: Option<Duration>,
) -> (DriveServer<Probe<D>>, ProbeHandle) {
    let handle = ProbeHandle::default();
    let probe = Probe {
        inner: device,
        handle: handle.clone(),
    };
    let server = DriveServer::new(
        probe,
        rig_config(axes),
        rig_identity(),
        watchdog.map(|w| w.as_nanos() as u64),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    (server, handle)
}

/// The in-process backend.
#[derive(Debug)]
pub struct InProcessRig<D: DriveDevice> {
    backend: InProcess<Probe<D>>,
    handle: ProbeHandle,
    axes: usize,
    make: Make<D>,
}

impl<D: DriveDevice> InProcessRig<D> {
    pub fn new(make: Make<D>, axes: usize) -> Self {
        let (server, handle) = server(make(), axes, None);
        Self {
            backend: InProcess::new(server),
            handle,
            axes,
            make,
        }
    }
}

impl<D: DriveDevice> Rig for InProcessRig<D> {
    type Backend = InProcess<Probe<D>>;
    type Device = D;

    fn backend(&mut self) -> &mut Self::Backend {
        &mut self.backend
    }
    fn config(&self) -> DriveConfig {
        rig_config(self.axes)
    }
    fn probe(&self) -> ProbeHandle {
        self.handle.clone()
    }
    fn fresh_device(&self) -> D {
        (self.make)()
    }
    fn restart_drive(&mut self, watchdog: Option<Duration>) {
        self.backend.server_mut().shutdown();
        let (server, handle) = server((self.make)(), self.axes, watchdog);
        self.backend = InProcess::new(server);
        self.handle = handle;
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
    /// Serves `server` on `config` with the given pacing.
    pub fn start<D: DriveDevice + Send + 'static>(
        config: &IpcConfig,
        mut server: DriveServer<D>,
        pacing: Pacing,
    ) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let config = config.clone();
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let handle = std::thread::spawn(move || {
            let mut end = DeviceEnd::open(&config).unwrap_or_else(|e| panic!("{e}"));
            let _ = ready_tx.send(());
            end.serve(
                &mut server,
                &ServeSettings::new(pacing),
                &flag,
                &AtomicBool::new(false),
                &mut |_| {},
            )
            .unwrap_or_else(|e| panic!("serve: {e}"))
        });
        let _ = ready_rx.recv_timeout(Duration::from_secs(10));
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

/// Exchange and start-up timeouts of the rigs: generous, a loaded CI machine may
/// deschedule a thread for a while; a test that expects a timeout sets its own.
pub const RIG_TIMEOUT: Duration = Duration::from_secs(10);

/// The iceoryx2 backend with its drive on a thread of this process.
#[derive(Debug)]
pub struct IpcRig<D: DriveDevice + Send + 'static> {
    // The controller end first: dropped before the drive.
    backend: ControllerEnd,
    drive: Option<DriveThread>,
    config: IpcConfig,
    handle: ProbeHandle,
    axes: usize,
    pacing: Pacing,
    make: Make<D>,
}

impl<D: DriveDevice + Send + 'static> IpcRig<D> {
    pub fn new(test: &str, make: Make<D>, axes: usize, pacing: Pacing) -> Self {
        let config = IpcConfig::new(&unique_prefix(test));
        let (server, handle) = server(make(), axes, None);
        let drive = DriveThread::start(&config, server, pacing);
        let backend = ControllerEnd::open(&config, RIG_TIMEOUT, RIG_TIMEOUT)
            .unwrap_or_else(|e| panic!("{e}"));
        backend
            .wait_for_drive(|| true)
            .unwrap_or_else(|e| panic!("{e}"));
        Self {
            backend,
            drive: Some(drive),
            config,
            handle,
            axes,
            pacing,
            make,
        }
    }

    pub fn config_ipc(&self) -> &IpcConfig {
        &self.config
    }

    /// Stops the drive (its ports are released) and returns what it served.
    pub fn stop_drive(&mut self) -> ServeReport {
        self.drive.take().map(DriveThread::stop).unwrap_or_default()
    }
}

impl<D: DriveDevice + Send + 'static> Rig for IpcRig<D> {
    type Backend = ControllerEnd;
    type Device = D;

    fn backend(&mut self) -> &mut Self::Backend {
        &mut self.backend
    }
    fn config(&self) -> DriveConfig {
        rig_config(self.axes)
    }
    fn probe(&self) -> ProbeHandle {
        self.handle.clone()
    }
    fn fresh_device(&self) -> D {
        (self.make)()
    }
    fn restart_drive(&mut self, watchdog: Option<Duration>) {
        self.stop_drive();
        let (server, handle) = server((self.make)(), self.axes, watchdog);
        self.handle = handle;
        self.drive = Some(DriveThread::start(&self.config, server, self.pacing));
        self.backend
            .wait_for_drive(|| true)
            .unwrap_or_else(|e| panic!("{e}"));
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
