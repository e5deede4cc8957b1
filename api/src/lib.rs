//! # api: the controller's northbound interface
//!
//! What a monitor, a client or a planner exchanges with a serving controller, beside
//! `hal`'s drive boundary and on the same transport:
//!
//! - [`message`]: the state sample, the goal request and response, the setpoint and the
//!   parameter request and response, fixed-size `#[repr(C)]`, each with its layout
//!   version in its type name: the one source of the layouts the Python client mirrors;
//! - `ipc` (feature `iceoryx2`): their `P/controller/*` services, both ends;
//! - `client` (feature `iceoryx2`): a typed client on those services, what `tdcctl`,
//!   the soak and the tests send;
//! - [`operator`]: the operator's stop and e-stop on a Unix socket only the
//!   controller's user can reach, for when the services cannot be.
//!
//! The controller's loop and command thread use the messages; only the controller's
//! service threads and the clients open the ports.

#[cfg(feature = "iceoryx2")]
pub mod client;
#[cfg(feature = "iceoryx2")]
pub mod ipc;
pub mod message;
pub mod operator;

pub use message::{
    GoalRequest, GoalResponse, JointState, ParamRequest, ParamResponse, Setpoint, StateSample,
    WireWaypoint,
};
