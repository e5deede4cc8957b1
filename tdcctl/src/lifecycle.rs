//! The controller's lifecycle: `tdcctl stop` (a controlled stop, then hold), `reset`
//! (a latched fault cleared), `enable` (a new session with the drive), `estop`.

use api::client::param;
use api::{GoalRequest, ParamRequest};
use hal::ipc::IpcConfig;

use crate::params::print_param;
use crate::{Cli, goals};

/// `tdcctl stop`.
pub fn stop(cli: &Cli, config: &IpcConfig, goal_id: u64) -> Result<u8, String> {
    let request = GoalRequest::new(GoalRequest::STOP, goal_id, 0);
    goals::send_goal(config, &request, false, cli.json)
}

/// `tdcctl reset`.
pub fn reset(cli: &Cli, config: &IpcConfig) -> Result<u8, String> {
    let r = param(config, ParamRequest::RESET, "")?;
    Ok(print_param(&r, cli.json))
}

/// `tdcctl enable`.
pub fn enable(cli: &Cli, config: &IpcConfig) -> Result<u8, String> {
    let r = param(config, ParamRequest::ENABLE, "")?;
    Ok(print_param(&r, cli.json))
}

/// `tdcctl estop`: every controller and drive on the prefix to its safe output.
pub fn estop(cli: &Cli, config: &IpcConfig) -> Result<u8, String> {
    let n = hal::ipc::estop::raise(config).map_err(|e| e.to_string())?;
    if n == 0 {
        return Err(format!(
            "no controller or drive watches the emergency stop on service prefix {}",
            cli.service_prefix
        ));
    }
    eprintln!(
        "emergency stop raised on {} ({n} watching)",
        cli.service_prefix
    );
    Ok(0)
}
