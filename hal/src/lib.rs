//! # hal: the hardware abstraction layer of the TDC control service
//!
//! Everything the controller and a drive (real or simulated) must agree on, and nothing
//! of control laws or plant models:
//!
//! - [`message`]: the fixed-size [`DriveCommand`] and [`DriveFeedback`] that cross the
//!   process boundary, with validation of everything a peer could get wrong;
//! - [`encoder`]: raw wrapping encoder counters ↔ SI joint positions;
//! - [`backend`]: the controller's per-cycle trait [`DriveBackend`] and its error kinds;
//! - [`device`]: the drive's side, [`DriveDevice`], and the [`DeviceServer`] rules that
//!   every backend applies identically;
//! - [`in_process`]: a backend with the device linked in, one period per exchange;
//! - `ipc` (feature `iceoryx2`): both ends over iceoryx2 zero-copy shared memory:
//!   `ControllerEnd` (a backend) and `DeviceEnd` (the library API of a drive process);
//! - [`rt`]: real-time thread set-up (SCHED_FIFO, mlockall, affinity, …) and the
//!   preflight that checks it, for the controller's loop and a drive process alike.

pub mod backend;
pub mod device;
pub mod encoder;
pub mod in_process;
#[cfg(feature = "iceoryx2")]
pub mod ipc;
pub mod message;
pub mod rt;

pub use backend::{DriveBackend, ErrorKind, HalError};
pub use device::{Advance, DeviceServer, DriveDevice};
pub use encoder::{EncoderDecoder, EncoderSpec};
pub use in_process::InProcess;
pub use message::{CommandMode, DriveCommand, DriveFeedback, MAX_AXES};
