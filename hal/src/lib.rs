//! # hal: the hardware abstraction layer of the TDC control service
//!
//! Everything the controller and a drive (real or simulated) must agree on, and nothing
//! of control laws or plant models:
//!
//! - [`message`]: the fixed-size messages that cross the process boundary (per cycle
//!   [`DriveCommand`] and [`DriveFeedback`]; per session [`SessionRequest`] and
//!   [`SessionReply`] with the [`DriveConfig`] both ends must agree on), typed
//!   [`Faults`] and [`Status`], with validation of everything a peer could get wrong;
//! - [`handshake`]: comparing two drive configurations field by field, and saying how
//!   they differ in the preset's own words;
//! - [`encoder`]: raw wrapping encoder counters ↔ SI joint positions;
//! - [`backend`]: the controller's side, [`DriveBackend`], and its error kinds;
//! - [`device`]: the drive API, [`DriveDevice`]: fallible, with lifecycle hooks, what a
//!   simulator, the [`mock`] drive or a real drive-I/O adapter implements;
//! - [`server`]: [`DriveServer`], the drive side's one state machine (session, pacing,
//!   watchdog) that every transport runs;
//! - [`in_process`]: a backend with the device linked in;
//! - `ipc` (feature `iceoryx2`): both ends over iceoryx2 zero-copy shared memory:
//!   `ControllerEnd` (a backend) and `DeviceEnd` (the library API of a drive process);
//! - `conformance` (feature `conformance`): the backend conformance suite, generic over
//!   a rig that a third-party transport implements;
//! - [`clock`]: the clocks handed to the server and the loop;
//! - [`rt`]: real-time thread set-up (SCHED_FIFO, mlockall, affinity, …) and the
//!   preflight that checks it, for the controller's loop and a drive process alike.

pub mod backend;
pub mod clock;
#[cfg(feature = "conformance")]
pub mod conformance;
pub mod device;
pub mod encoder;
pub mod handshake;
pub mod in_process;
#[cfg(feature = "iceoryx2")]
pub mod ipc;
pub mod message;
pub mod mock;
pub mod rt;
pub mod server;

pub use backend::{DriveBackend, ErrorKind, HalError};
pub use clock::{Clock, ManualClock, MonotonicClock};
pub use device::{Activation, DeviceError, DriveDevice, Written};
pub use encoder::{EncoderDecoder, EncoderSpec};
pub use in_process::InProcess;
pub use message::{
    AxisConfig, CommandMode, DeviceErrorKind, DriveCommand, DriveConfig, DriveFeedback, Faults,
    Identity, MAX_AXES, NO_GRID_PHASE, SessionReply, SessionRequest, Status,
};
pub use mock::{MockDrive, MockSettings};
pub use server::{DriveEvent, DriveServer, State};
