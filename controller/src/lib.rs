//! # controller: the TDC control service's controller
//!
//! - [`law`]: TDC, TDCSA and TDCGE, pure per-step functions;
//! - [`trajectory`]: the paper's reference trajectories with exact derivatives;
//! - [`cycle`]: one control cycle over any [`hal::DriveBackend`];
//! - [`envelope`]: the motion envelope checked before every send, and the controlled
//!   stop;
//! - [`recorder`]: the lock-free, loss-counting cycle recorder and its writer thread;
//! - [`report`]: the tracking table and the summary JSON;
//! - [`serve`]: a serving controller between sessions (faulted → reset → enable →
//!   handshake);
//! - [`runtime`]: the loop that owns time (lockstep or 1 kHz on an absolute clock);
//! - [`timing`]: allocation-free timing histograms.
//!
//! The crate sees only `hal` traits and the validated `config` parameters; which
//! backend answers (a linked-in simulator, shared memory to a plant simulator or to
//! drive I/O) is decided by the binary.

pub mod command;
pub mod cycle;
pub mod envelope;
pub mod law;
pub mod parts;
pub mod plan;
pub mod progress;
pub mod recorder;
pub mod report;
pub mod runtime;
pub mod serve;
#[cfg(feature = "iceoryx2")]
pub mod service;
#[cfg(feature = "iceoryx2")]
pub mod stream;
pub mod supervisor;
/// Real-time thread set-up lives in `hal` (a drive process needs it too).
pub use hal::rt;
pub mod timing;
pub mod trajectory;

pub use cycle::{Controller, CycleRecord, NoClock, RunError};
pub use law::{Reference, TdcLaw};

/// The commit the workspace was built from (`git rev-parse --short=12 HEAD`, or
/// `unknown` outside a git checkout), for the reports the lab writes.
pub const COMMIT: &str = env!("TDC_COMMIT");
