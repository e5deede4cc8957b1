//! The iceoryx2 transport: both ends of the drive channels over zero-copy shared memory.
//!
//! Four publish-subscribe services under one prefix `P`, and two event services that
//! wake the receivers:
//!
//! | service                   | payload          | publisher      | subscriber     |
//! |---------------------------|------------------|----------------|----------------|
//! | `P/drive/command`         | `DriveCommand`   | the controller | the drive      |
//! | `P/drive/feedback`        | `DriveFeedback`  | the drive      | the controller |
//! | `P/drive/session/request` | `SessionRequest` | the controller | the drive      |
//! | `P/drive/session/reply`   | `SessionReply`   | the drive      | the controller |
//! | `P/drive/command` (event) | wakes the drive  | the controller | the drive      |
//! | `P/drive/feedback` (event)| wakes the controller | the drive  | the controller |
//!
//! A session message wakes its receiver through the event of the same direction, so
//! each end waits on one listener. Every service admits one publisher and one
//! subscriber, keeps no history and is created by whichever end comes first with the
//! same settings; an end that finds a service with other settings refuses it. So while
//! a controller runs, no other process can inject commands, and while a drive serves,
//! no other process can answer in its place. iceoryx2 creates the channels' shared
//! memory mode 0600: only the same user can join at all. The prefix also becomes
//! iceoryx2's file prefix, so pairs on different prefixes (and tests running in
//! parallel) never see each other's nodes.
//!
//! Waiting:
//! - The controller, and a drive in lockstep, spin-then-block: poll the subscriber for
//!   [`IpcConfig::spin`] (the round trip is then that of shared memory, a few µs, when
//!   both sides are busy), then block on the listener (the CPU is free; the wake-up
//!   across CPUs costs tens to hundreds of µs).
//! - A drive in real time knows when the next command is due (the server's
//!   [`next_command_due`](crate::DriveServer::next_command_due), from the command
//!   stamps): it sleeps on its listener until [`ServeSettings::wake_early`] before that,
//!   then polls, so that the exchange costs about a lockstep round trip and the CPU
//!   idles between cycles.
//!
//! Our code allocates nothing on either end's per-message path; iceoryx2 0.10 itself
//! allocates one small reference-counted block per sent sample (`Publisher::loan_uninit`):
//! one allocation and one free per message, `tests/ipc_alloc.rs`.
//!
//! - [`ControllerEnd`] implements [`DriveBackend`](crate::DriveBackend).
//! - [`DeviceEnd`] is the library API of a drive process: [`DeviceEnd::serve`] a
//!   [`DriveServer`](crate::DriveServer) in lockstep or real time;
//!   [`process::serve_process`] is the whole body of a drive process around it
//!   (real-time set-up, e-stop, lifecycle log), which `plant-sim` and `ecat-drive`
//!   share.
//!
//! The controller's own services under the same prefix (`P/controller/*`: its state
//! stream, goals, parameters, setpoints) are the `api` crate's, built on
//! [`endpoint`]'s side services.
//!
//! The emergency stop is the event service `P/estop`: any process of the same user may
//! notify it ([`estop::raise`]); each end watches it on a thread of its own
//! ([`estop::EstopWatcher`]) that raises a flag its loop reads every cycle.
//!
//! iceoryx2's own signal handling is disabled on every node: the application owns
//! SIGINT/SIGTERM (with `ctrlc`) and shuts down by dropping the ends, which removes
//! every file it created.

mod controller_end;
mod device_end;
pub mod endpoint;
pub mod estop;
pub mod process;

use std::time::Duration;

use iceoryx2::config::Config;
use iceoryx2::prelude::{FileName, SemanticString as _};

pub use controller_end::ControllerEnd;
pub use device_end::{Answer, DeviceEnd, Pacing, Received, ServeReport, ServeSettings};

/// Where and how the two ends meet. Both ends must use the same prefix.
#[derive(Debug, Clone, PartialEq)]
pub struct IpcConfig {
    /// 1 to 48 characters of `[A-Za-z0-9_-]`.
    pub service_prefix: String,
    /// How long a receiver busy-polls before it blocks on the event.
    pub spin: Duration,
}

impl IpcConfig {
    /// Default spin: longer than a lockstep round trip across two busy CPUs, short
    /// enough that a waiting end mostly sleeps.
    pub const DEFAULT_SPIN: Duration = Duration::from_micros(100);

    pub fn new(service_prefix: &str) -> Self {
        Self {
            service_prefix: service_prefix.to_owned(),
            spin: Self::DEFAULT_SPIN,
        }
    }

    /// `"<prefix>/drive/command"`.
    pub fn command_service(&self) -> String {
        format!("{}/drive/command", self.service_prefix)
    }

    /// `"<prefix>/drive/feedback"`.
    pub fn feedback_service(&self) -> String {
        format!("{}/drive/feedback", self.service_prefix)
    }

    /// `"<prefix>/drive/session/request"`.
    pub fn session_request_service(&self) -> String {
        format!("{}/drive/session/request", self.service_prefix)
    }

    /// `"<prefix>/drive/session/reply"`.
    pub fn session_reply_service(&self) -> String {
        format!("{}/drive/session/reply", self.service_prefix)
    }

    /// `"<prefix>/estop"`: the emergency stop (an event service).
    pub fn estop_service(&self) -> String {
        format!("{}/estop", self.service_prefix)
    }

    /// The iceoryx2 file prefix of this pair: every file it creates in `/dev/shm` and in
    /// iceoryx2's root directory starts with it.
    pub fn file_prefix(&self) -> String {
        format!("tdc_{}_", self.service_prefix)
    }

    fn validate(&self) -> Result<(), IpcError> {
        let p = &self.service_prefix;
        if p.is_empty()
            || p.len() > 48
            || !p
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
        {
            return Err(IpcError::Prefix(p.clone()));
        }
        Ok(())
    }

    /// Refuses a prefix whose iceoryx2 files another user has made, or whose node
    /// counter was truncated: either would make this end fail or hang later, inside
    /// iceoryx2, with a message that names neither the file nor the cause.
    fn check_files(&self) -> Result<(), IpcError> {
        use std::os::unix::fs::MetadataExt as _;
        let prefix = self.file_prefix();
        // SAFETY: geteuid has no preconditions and cannot fail.
        let me = unsafe { libc::geteuid() };
        let mut dirs = vec![std::path::PathBuf::from("/dev/shm")];
        let root = std::path::Path::new("/tmp/iceoryx2");
        dirs.push(root.to_owned());
        for sub in ["nodes", "services"] {
            dirs.push(root.join(sub));
        }
        // iceoryx2's folders: another user who made them first (any user may, after a
        // boot) or may write into them can rename a service's files and hide it from
        // every client, the stop and the e-stop among them.
        for dir in &dirs[1..] {
            let Ok(meta) = std::fs::symlink_metadata(dir) else {
                continue;
            };
            let mode = meta.mode() & 0o7777;
            let foreign = meta.uid() != me && meta.uid() != 0;
            // World-writable with the sticky bit (a tmpfs' 1777) lets nobody rename
            // another's entries: taken.
            let open = (mode & 0o002 != 0 && mode & 0o1000 == 0) || meta.file_type().is_symlink();
            if foreign || open {
                return Err(IpcError::UnsafeDir {
                    dir: dir.display().to_string(),
                    owner: user_name(meta.uid()),
                    mode,
                    why: if foreign {
                        "owned by another user than this one or root"
                    } else if meta.file_type().is_symlink() {
                        "a symbolic link"
                    } else {
                        "writable by others (without the sticky bit)"
                    },
                });
            }
        }
        for dir in dirs {
            let Ok(entries) = std::fs::read_dir(&dir) else {
                continue;
            };
            for e in entries.flatten() {
                let name = e.file_name();
                let name = name.to_string_lossy();
                if !name.starts_with(&prefix) {
                    continue;
                }
                let Ok(meta) = e.metadata() else { continue };
                let file = e.path().display().to_string();
                if meta.uid() != me {
                    return Err(IpcError::Foreign {
                        file,
                        owner: user_name(meta.uid()),
                        prefix: self.service_prefix.clone(),
                    });
                }
                if name.ends_with(".global_mgmt") && meta.len() != GLOBAL_MGMT_BYTES {
                    // iceoryx2 creates the counter empty and then sizes it: another end
                    // starting at this moment shows it at 0 bytes for a few µs. Only a
                    // size that stays wrong is corrupt.
                    let settled = (0..100).any(|_| {
                        std::thread::sleep(std::time::Duration::from_millis(1));
                        std::fs::metadata(e.path()).map_or(true, |m| m.len() == GLOBAL_MGMT_BYTES)
                    });
                    if !settled {
                        let bytes = std::fs::metadata(e.path()).map_or(meta.len(), |m| m.len());
                        return Err(IpcError::Corrupt {
                            file,
                            bytes,
                            prefix: self.service_prefix.clone(),
                        });
                    }
                }
            }
        }
        Ok(())
    }

    /// Why a node could not be made on this prefix: a node counter whose contents were
    /// written over (any 16 bytes) is named, with its mode and owner.
    fn node_error(&self, e: impl core::fmt::Debug) -> IpcError {
        use std::os::unix::fs::MetadataExt as _;
        let reason = format!("{e:?}");
        if reason.contains("UnableToGenerateUniqueNodeId") {
            let counter = std::fs::read_dir("/dev/shm").ok().and_then(|d| {
                d.flatten().find(|e| {
                    let n = e.file_name();
                    let n = n.to_string_lossy();
                    n.starts_with(&self.file_prefix()) && n.ends_with(".global_mgmt")
                })
            });
            if let Some(entry) = counter
                && let Ok(meta) = entry.metadata()
            {
                return IpcError::CorruptCounter {
                    file: entry.path().display().to_string(),
                    mode: meta.mode() & 0o7777,
                    owner: user_name(meta.uid()),
                    prefix: self.service_prefix.clone(),
                };
            }
        }
        IpcError::Node {
            prefix: self.service_prefix.clone(),
            reason,
        }
    }

    fn iceoryx_config(&self) -> Result<Config, IpcError> {
        // Defaults, not a config file found on the machine: both ends must agree.
        let mut config = Config::default();
        config.global.prefix = FileName::new(self.file_prefix().as_bytes())
            .map_err(|_| IpcError::Prefix(self.service_prefix.clone()))?;
        Ok(config)
    }
}

/// Size of iceoryx2 0.10's per-prefix node counter segment (`….global_mgmt`).
const GLOBAL_MGMT_BYTES: u64 = 16;

/// `name (uid N)`, or `uid N` if the user has no name.
fn user_name(uid: u32) -> String {
    // SAFETY: getpwuid returns a pointer into static storage or null; it is read at
    // once, on this thread, at start-up.
    let name = unsafe {
        let pw = libc::getpwuid(uid);
        if pw.is_null() || (*pw).pw_name.is_null() {
            None
        } else {
            Some(
                std::ffi::CStr::from_ptr((*pw).pw_name)
                    .to_string_lossy()
                    .into_owned(),
            )
        }
    };
    match name {
        Some(n) => format!("{n} (uid {uid})"),
        None => format!("uid {uid}"),
    }
}

/// A start-up failure of an end. Each names the service prefix and what to do.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum IpcError {
    #[error("service prefix {0:?}: must be 1 to 48 characters of [A-Za-z0-9_-]")]
    Prefix(String),
    #[error("service prefix {prefix}: cannot create the iceoryx2 node: {reason}")]
    Node { prefix: String, reason: String },
    #[error("service {service}: cannot open or create it: {reason}")]
    Service { service: String, reason: String },
    #[error(
        "service {service} exists with other settings ({found}); it must admit exactly one \
         publisher and one subscriber and keep no history: refusing to use it"
    )]
    Incompatible { service: String, found: String },
    #[error(
        "service {service} already has its {role}: another {peer} is running on service prefix \
         {prefix}; stop it or choose another --service-prefix"
    )]
    Taken {
        service: String,
        role: &'static str,
        peer: &'static str,
        prefix: String,
    },
    #[error("service {service}: cannot create the {port}: {reason}")]
    Port {
        service: String,
        port: &'static str,
        reason: String,
    },
    #[error(
        "no drive answered on service prefix {prefix} within {timeout_s} s: is plant-sim \
         running with --service-prefix {prefix}?"
    )]
    NoDrive { prefix: String, timeout_s: f64 },
    #[error(
        "{file} is owned by {owner}, not by this user: another user holds service prefix \
         {prefix}; remove the file as that user or root (rm {file}) or choose another \
         --service-prefix"
    )]
    Foreign {
        file: String,
        owner: String,
        prefix: String,
    },
    #[error(
        "{file} is {bytes} bytes, iceoryx2's node counter has 16: it was tampered with; with \
         no process on service prefix {prefix} running, remove it (rm {file}) or choose \
         another --service-prefix"
    )]
    Corrupt {
        file: String,
        bytes: u64,
        prefix: String,
    },
    #[error(
        "{dir} ({owner}'s, mode {mode:o}) is {why}: another user could hide or replace this \
         controller's services; refused. Remove it as root when nothing runs (rm -r {dir}), \
         or run the pair with a private /tmp/iceoryx2 (docs/deployment.md)"
    )]
    UnsafeDir {
        dir: String,
        owner: String,
        mode: u32,
        why: &'static str,
    },
    #[error(
        "{file}: iceoryx2's node counter of service prefix {prefix} gives no node id (it was \
         written to: the file is {mode:o}, {owner}'s); with no process on the prefix \
         running, remove it (rm {file}) or choose another --service-prefix"
    )]
    CorruptCounter {
        file: String,
        mode: u32,
        owner: String,
        prefix: String,
    },
}

#[cfg(test)]
mod tests;
