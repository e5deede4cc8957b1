//! A typed client of a serving controller: the requests `tdcctl`, the soak and the
//! tests send, each with its wait and its errors named.
//!
//! - [`param`] / [`ask`]: one parameter request (get, set, status, reset, enable) and
//!   its answer;
//! - [`joints`]: the controller's joint names, from its state stream;
//! - [`follow`]: a goal sent and its responses until its end.

use std::time::{Duration, Instant};

use hal::ipc::IpcConfig;

use crate::ipc::command::{CommandClient, ParamClient};
use crate::ipc::stream::StateMonitor;
use crate::message::{ARG_BYTES, GoalRequest, GoalResponse, ParamRequest, ParamResponse};

/// Why a request got no answer (a refusal is an answer: its `result` says so).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ClientError {
    /// No controller serves the service on the prefix.
    #[error("no controller serves {what} on service prefix {prefix} (is it running with --serve?)")]
    NotServing { what: &'static str, prefix: String },
    /// The controller's state stream is empty: no session runs, or no controller.
    #[error("{0}")]
    NoState(String),
    /// No answer within the wait.
    #[error("the controller did not answer {what} within {wait_s} s (is it running?)")]
    NoAnswer { what: String, wait_s: u64 },
    /// No answer to a goal within the wait.
    #[error("the controller did not answer within {wait_s} s (is it running?)")]
    Silent { wait_s: u64 },
    /// The controller's end went away before a final response.
    #[error("the controller ended the goal without a result (it stopped?)")]
    Ended,
    /// An argument longer than the message holds.
    #[error("{arg:?}: {bytes} bytes, at most {max}")]
    TooLong {
        arg: String,
        bytes: usize,
        max: usize,
    },
    /// The transport failed (opening a port, sending, receiving).
    #[error("{0}")]
    Transport(String),
}

impl From<ClientError> for String {
    fn from(e: ClientError) -> Self {
        e.to_string()
    }
}

fn transport(e: impl std::fmt::Display) -> ClientError {
    ClientError::Transport(e.to_string())
}

/// One request to the parameter service of `config`'s controller and its answer
/// (see [`ask`] for the waits).
pub fn param(config: &IpcConfig, op: u32, arg: &str) -> Result<ParamResponse, ClientError> {
    let client = ParamClient::open(config).map_err(transport)?;
    if !client.server_present() {
        return Err(ClientError::NotServing {
            what: "parameters",
            prefix: config.service_prefix.clone(),
        });
    }
    ask(&client, op, arg)
}

/// One request on an open parameter client, and its answer: within 5 s, an enable
/// within 60 (it waits for the drive's handshake, up to its start-up timeout).
pub fn ask(client: &ParamClient, op: u32, arg: &str) -> Result<ParamResponse, ClientError> {
    let wait = if op == ParamRequest::ENABLE {
        Duration::from_secs(60)
    } else {
        Duration::from_secs(5)
    };
    if arg.len() > ARG_BYTES {
        return Err(ClientError::TooLong {
            arg: arg.to_owned(),
            bytes: arg.len(),
            max: ARG_BYTES,
        });
    }
    let pending = client
        .send(&ParamRequest::new(op, u64::from(std::process::id()), arg))
        .map_err(transport)?;
    pending
        .next(wait)
        .map_err(transport)?
        .ok_or_else(|| ClientError::NoAnswer {
            what: format!("{arg:?}"),
            wait_s: wait.as_secs(),
        })
}

/// The controller's joint names: from its parameter service's status first (no monitor
/// place taken: eight idle watchers may hold them all), else from one sample of its
/// state stream (the monitor is closed again at once).
pub fn joints(config: &IpcConfig) -> Result<Vec<String>, ClientError> {
    if let Some((joints, state)) = served_joints(config) {
        if matches!(state.as_str(), "faulted" | "disabled") {
            return Err(ClientError::NoState(format!(
                "the controller on service prefix {} runs no session (a fault ended it: \
                 see `tdcctl status`, then `tdcctl reset` and `tdcctl enable`)",
                config.service_prefix
            )));
        }
        return Ok(joints);
    }
    let mut monitor = StateMonitor::open(config).map_err(transport)?;
    let s = monitor
        .latest(Duration::from_secs(2))
        .map_err(transport)?
        .ok_or_else(|| {
            let serving = ParamClient::open(config)
                .ok()
                .is_some_and(|c| c.server_present());
            ClientError::NoState(if serving {
                format!(
                    "the controller on service prefix {} runs no session (a fault ended it: \
                     see `tdcctl status`, then `tdcctl reset` and `tdcctl enable`)",
                    config.service_prefix
                )
            } else {
                format!(
                    "no controller publishes its state on service prefix {}",
                    config.service_prefix
                )
            })
        })?;
    Ok(s.joint[..(s.axes as usize).min(hal::MAX_AXES)]
        .iter()
        .map(|j| hal::message::fixed_str(&j.name).to_owned())
        .collect())
}

/// The joints of a serving controller and its state, from its `status` answer (`None`:
/// none serves, or one too old to say).
pub fn served_joints(config: &IpcConfig) -> Option<(Vec<String>, String)> {
    let r = param(config, ParamRequest::STATUS, "").ok()?;
    let v: serde_json::Value = serde_json::from_str(r.text()).ok()?;
    let joints: Vec<String> = v["joints"]
        .as_array()?
        .iter()
        .map(|j| j.as_str().map(str::to_owned))
        .collect::<Option<_>>()?;
    let state = v["state"].as_str().unwrap_or("").to_owned();
    (!joints.is_empty()).then_some((joints, state))
}

/// Sends a goal and hands each response to `on_response` until its end (or, with
/// `no_wait`, its first answer); returns the last response. A live controller answers
/// at once (accepted or refused); one that does not within 5 s is gone (a crashed
/// controller's service can still look served).
pub fn follow(
    client: &CommandClient,
    config: &IpcConfig,
    request: &GoalRequest,
    no_wait: bool,
    mut on_response: impl FnMut(&GoalResponse),
) -> Result<GoalResponse, ClientError> {
    if !client.server_present() {
        return Err(ClientError::NotServing {
            what: "goals",
            prefix: config.service_prefix.clone(),
        });
    }
    let pending = client.send(request).map_err(transport)?;
    let mut answered = false;
    let asked = Instant::now();
    loop {
        match pending.next(Duration::from_secs(5)).map_err(transport)? {
            Some(r) => {
                answered = true;
                on_response(&r);
                if r.is_final() || no_wait {
                    return Ok(r);
                }
            }
            None if !pending.is_connected() => return Err(ClientError::Ended),
            None if !answered && asked.elapsed() >= Duration::from_secs(5) => {
                return Err(ClientError::Silent { wait_s: 5 });
            }
            None => {}
        }
    }
}
