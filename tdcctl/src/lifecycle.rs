//! The controller's lifecycle: `tdcctl stop` (a controlled stop, then hold), `reset`
//! (a latched fault cleared), `enable` (a new session with the drive), `estop`.

use api::client::param;
use api::{GoalRequest, ParamRequest};
use hal::ipc::IpcConfig;

use crate::params::print_param;
use crate::{Cli, goals};

/// `tdcctl stop`: over the goal service (a controlled stop, then hold); where that
/// cannot be reached (no free client slot, the prefix's shared files tampered with),
/// over the operator's socket (a controlled stop, then the drive disabled and the
/// controller ended).
pub fn stop(cli: &Cli, config: &IpcConfig, goal_id: u64) -> Result<u8, String> {
    let request = GoalRequest::new(GoalRequest::STOP, goal_id, 0);
    match goals::send_goal(config, &request, false, cli.json) {
        Ok(code) => Ok(code),
        Err(service) => {
            let dir = api::operator::runtime_dir();
            api::operator::send(&dir, &cli.service_prefix, api::operator::Request::Stop)
                .map_err(|e| format!("{service}; and the operator's socket: {e}"))?;
            eprintln!(
                "the goal service is unreachable ({service}): stopped over the operator's \
                 socket; the controller on {} ends with a controlled stop",
                cli.service_prefix
            );
            Ok(0)
        }
    }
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

/// `tdcctl estop`: every controller and drive on the prefix to its safe output, over
/// the prefix's e-stop event and over the operator's socket; raised if either takes it.
pub fn estop(cli: &Cli, config: &IpcConfig) -> Result<u8, String> {
    let event = hal::ipc::estop::raise(config).map_err(|e| e.to_string());
    let dir = api::operator::runtime_dir();
    let socket = api::operator::send(&dir, &cli.service_prefix, api::operator::Request::Estop);
    match (event, socket) {
        (Ok(n), Ok(())) => eprintln!(
            "emergency stop raised on {} ({n} watching the event; the controller's \
             operator socket took it)",
            cli.service_prefix
        ),
        (Ok(n), Err(_)) if n > 0 => eprintln!(
            "emergency stop raised on {} ({n} watching)",
            cli.service_prefix
        ),
        (Err(e), Ok(())) => eprintln!(
            "emergency stop raised on {} over the operator's socket (the e-stop event \
             is unreachable: {e})",
            cli.service_prefix
        ),
        (Ok(_), Err(_)) => {
            return Err(format!(
                "no controller or drive watches the emergency stop on service prefix {}",
                cli.service_prefix
            ));
        }
        (Err(e), Err(s)) => {
            return Err(format!(
                "the emergency stop reached nothing on service prefix {}: the event: {e}; \
                 the operator's socket: {s}",
                cli.service_prefix
            ));
        }
    }
    Ok(0)
}
