//! `--spawn-plant`: plant-sim as a child process of the controller.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use config::Preset;
use config::runtime::Mode;

use crate::{AppError, Cli};

/// plant-sim as a child process: in its own process group, so that the terminal's
/// Ctrl-C reaches only the controller, which disables the drive before it stops the
/// child; and killed by the kernel if the controller dies first.
pub(crate) struct PlantChild {
    pub(crate) child: Arc<Mutex<std::process::Child>>,
}

impl PlantChild {
    pub(crate) fn spawn(cli: &Cli, preset: &Preset) -> Result<Self, AppError> {
        use std::os::unix::process::CommandExt;
        let exe = match &cli.plant_sim {
            Some(p) => p.clone(),
            None => std::env::current_exe()
                .map_err(|e| AppError::Startup(format!("cannot locate this executable: {e}")))?
                .with_file_name("plant-sim"),
        };
        if !exe.is_file() {
            return Err(AppError::Startup(format!(
                "--spawn-plant: no plant-sim at {}: build it with `cargo build --release` \
                 (or give --plant-sim PATH)",
                exe.display()
            )));
        }
        let mut cmd = std::process::Command::new(&exe);
        match &cli.preset.config {
            Some(path) => cmd.arg("--config").arg(path),
            None => cmd.arg("--preset").arg(&cli.preset.preset),
        };
        for s in &cli.preset.set {
            cmd.arg("--set").arg(s);
        }
        let mode = match preset.runtime.mode {
            Mode::Lockstep => "lockstep",
            Mode::Realtime => "realtime",
        };
        cmd.arg("--service-prefix")
            .arg(preset.runtime.service_prefix())
            .arg("--mode")
            .arg(mode)
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .process_group(0);
        // SAFETY: prctl and getppid are async-signal-safe and touch only the child.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                Ok(())
            });
        }
        let child = cmd
            .spawn()
            .map_err(|e| AppError::Startup(format!("cannot start {}: {e}", exe.display())))?;
        tracing::info!(pid = child.id(), exe = %exe.display(), "plant-sim started");
        Ok(Self {
            child: Arc::new(Mutex::new(child)),
        })
    }

    /// An error if the child has exited (it should serve until stopped).
    pub(crate) fn check_running(child: &Mutex<std::process::Child>) -> Result<(), AppError> {
        let mut c = child.lock().unwrap_or_else(|p| p.into_inner());
        match c.try_wait() {
            Ok(None) => Ok(()),
            Ok(Some(status)) => Err(AppError::Startup(format!(
                "plant-sim exited ({status}) before it served; see its error above"
            ))),
            Err(e) => Err(AppError::Startup(format!("cannot watch plant-sim: {e}"))),
        }
    }

    /// SIGTERM, then waits (SIGKILL after 5 s) and reaps it.
    pub(crate) fn stop(&self) {
        let mut c = self.child.lock().unwrap_or_else(|p| p.into_inner());
        if let Ok(Some(_)) = c.try_wait() {
            return;
        }
        // SAFETY: a plain syscall on our own child's pid, which is not reaped yet.
        unsafe { libc::kill(c.id() as libc::pid_t, libc::SIGTERM) };
        let deadline = std::time::Instant::now() + Duration::from_secs(5);
        loop {
            match c.try_wait() {
                Ok(Some(status)) if status.success() => {
                    tracing::info!("plant-sim stopped");
                    return;
                }
                Ok(Some(status)) => {
                    tracing::warn!("plant-sim ended with {status}");
                    return;
                }
                Ok(None) if std::time::Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(10));
                }
                _ => {
                    tracing::warn!("plant-sim did not stop on SIGTERM: killing it");
                    let _ = c.kill();
                    let _ = c.wait();
                    return;
                }
            }
        }
    }
}

impl Drop for PlantChild {
    fn drop(&mut self) {
        self.stop();
    }
}
