//! The controller's services over iceoryx2, beside the drive's under the same prefix
//! `P` (each on a node of its own, as `hal::ipc::endpoint` builds side services):
//!
//! | service                 | kind             | payload                            |
//! |-------------------------|------------------|------------------------------------|
//! | `P/controller/state`    | publish-subscribe| [`StateSample`](crate::StateSample), lossy, for monitors |
//! | `P/controller/command`  | request-response | [`GoalRequest`](crate::GoalRequest) → [`GoalResponse`](crate::GoalResponse)s |
//! | `P/controller/param`    | request-response | [`ParamRequest`](crate::ParamRequest) → [`ParamResponse`](crate::ParamResponse) |
//! | `P/controller/setpoint` | publish-subscribe| [`Setpoint`](crate::Setpoint), streamed |
//!
//! - [`stream`]: the state stream's publisher and its monitors;
//! - [`command`]: the goal and parameter services, both ends;
//! - [`setpoint`]: streamed setpoints, both ends.

pub mod command;
pub mod setpoint;
pub mod stream;

use hal::ipc::IpcConfig;

/// The names of the controller's services on a prefix.
pub trait Services {
    /// `"<prefix>/controller/state"`: the controller's state stream (publish-subscribe).
    fn state_service(&self) -> String;
    /// `"<prefix>/controller/command"`: goals for the controller (request-response).
    fn command_service_name(&self) -> String;
    /// `"<prefix>/controller/param"`: parameters and status (request-response).
    fn param_service(&self) -> String;
    /// `"<prefix>/controller/setpoint"`: streamed setpoints (publish-subscribe).
    fn setpoint_service(&self) -> String;
}

impl Services for IpcConfig {
    fn state_service(&self) -> String {
        format!("{}/controller/state", self.service_prefix)
    }

    fn command_service_name(&self) -> String {
        format!("{}/controller/command", self.service_prefix)
    }

    fn param_service(&self) -> String {
        format!("{}/controller/param", self.service_prefix)
    }

    fn setpoint_service(&self) -> String {
        format!("{}/controller/setpoint", self.service_prefix)
    }
}
