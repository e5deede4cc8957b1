//! The controller's command service: a request-response service `P/controller/command`
//! with one server (the controller's command thread, never its loop) and up to
//! [`MAX_CLIENTS`] clients (`tdcctl`, a planner). A client sends a [`GoalRequest`]; the
//! server answers with a stream of [`GoalResponse`]s on the same request: `accepted` or
//! `refused`, then the goal's end (`succeeded`, `aborted`, `preempted`, `stopped`).

use core::fmt::Debug;
use std::time::{Duration, Instant};

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::pending_response::PendingResponse;
use iceoryx2::port::client::Client;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::{PortFactory as _, ServiceName};
use iceoryx2::service::port_factory::request_response::PortFactory;

use super::endpoint::{Domain, Service, side_node};
use super::{IpcConfig, IpcError};
use crate::backend::{ErrorKind, HalError};
use crate::message::{GoalRequest, GoalResponse};

/// Clients that may command one controller at once.
pub const MAX_CLIENTS: usize = 4;

type Factory = PortFactory<Service, GoalRequest, (), GoalResponse, ()>;

/// A request being answered, held by the server until its goal ends.
pub type ActiveGoal = ActiveRequest<Service, GoalRequest, (), GoalResponse, ()>;

struct Opened<P> {
    port: P,
    _service: Factory,
    _node: iceoryx2::node::Node<Service>,
    _domain: Domain,
}

fn open<P>(
    config: &IpcConfig,
    node_name: &str,
    make: impl FnOnce(&Factory) -> Result<P, IpcError>,
) -> Result<Opened<P>, IpcError> {
    let name = config.command_service_name();
    let (node, domain) = side_node(config, node_name)?;
    let service = node
        .service_builder(&ServiceName::new(&name).map_err(|e| IpcError::Service {
            service: name.clone(),
            reason: format!("{e:?}"),
        })?)
        .request_response::<GoalRequest, GoalResponse>()
        .max_servers(1)
        .max_clients(MAX_CLIENTS)
        .max_active_requests_per_client(4)
        .max_response_buffer_size(8)
        .open_or_create()
        .map_err(|e| IpcError::Service {
            service: name.clone(),
            reason: format!("{e:?}"),
        })?;
    let c = service.static_config();
    if c.max_servers() != 1 {
        return Err(IpcError::Incompatible {
            service: name,
            found: format!("max_servers {}", c.max_servers()),
        });
    }
    let port = make(&service)?;
    Ok(Opened {
        port,
        _service: service,
        _node: node,
        _domain: domain,
    })
}

/// The controller's end (its command thread).
pub struct CommandServer {
    opened: Opened<Server<Service, GoalRequest, (), GoalResponse, ()>>,
}

impl Debug for CommandServer {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("CommandServer").finish_non_exhaustive()
    }
}

impl CommandServer {
    /// Opens (or creates) the command service; refused if another controller serves it.
    pub fn open(config: &IpcConfig) -> Result<Self, IpcError> {
        let (service, prefix) = (config.command_service_name(), config.service_prefix.clone());
        let opened = open(config, "tdc-command", |f| {
            f.server_builder().create().map_err(|_| IpcError::Taken {
                service,
                role: "command server",
                peer: "controller",
                prefix,
            })
        })?;
        Ok(Self { opened })
    }

    /// The next request, if one has come.
    pub fn receive(&self) -> Result<Option<ActiveGoal>, HalError> {
        self.opened
            .port
            .receive()
            .map_err(|_| HalError::new(ErrorKind::Transport, "cannot receive a command"))
    }
}

/// Sends one response on a request being answered.
pub fn respond(request: &ActiveGoal, response: &GoalResponse) -> Result<(), HalError> {
    request
        .send_copy(*response)
        .map_err(|_| HalError::new(ErrorKind::Transport, "cannot send a response"))
}

/// A client's end (`tdcctl`).
pub struct CommandClient {
    opened: Opened<Client<Service, GoalRequest, (), GoalResponse, ()>>,
    prefix: String,
}

impl Debug for CommandClient {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("CommandClient")
            .field("prefix", &self.prefix)
            .finish_non_exhaustive()
    }
}

/// A sent request whose responses are awaited.
pub struct PendingGoal {
    pending: PendingResponse<Service, GoalRequest, (), GoalResponse, ()>,
}

impl Debug for PendingGoal {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("PendingGoal").finish_non_exhaustive()
    }
}

impl PendingGoal {
    /// The next response, waiting at most `timeout` (polled every millisecond); `None`
    /// on timeout.
    pub fn next(&self, timeout: Duration) -> Result<Option<GoalResponse>, HalError> {
        let end = Instant::now() + timeout;
        loop {
            if let Some(r) = self
                .pending
                .receive()
                .map_err(|_| HalError::new(ErrorKind::Transport, "cannot receive a response"))?
            {
                return Ok(Some(*r.payload()));
            }
            if Instant::now() >= end {
                return Ok(None);
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Whether the server still holds the request (its goal has not ended).
    pub fn is_connected(&self) -> bool {
        self.pending.is_connected()
    }
}

impl CommandClient {
    /// Opens the command service as a client (at most [`MAX_CLIENTS`] at once).
    pub fn open(config: &IpcConfig) -> Result<Self, IpcError> {
        let service = config.command_service_name();
        let opened = open(config, "tdc-client", |f| {
            f.client_builder().create().map_err(|e| IpcError::Port {
                service,
                port: "command client",
                reason: format!("{e:?}: at most {MAX_CLIENTS} clients at once"),
            })
        })?;
        Ok(Self {
            opened,
            prefix: config.service_prefix.clone(),
        })
    }

    /// Whether a controller serves the commands.
    pub fn server_present(&self) -> bool {
        self.opened._service.dynamic_config().number_of_servers() > 0
    }

    /// Sends `request`.
    pub fn send(&self, request: &GoalRequest) -> Result<PendingGoal, HalError> {
        let pending = self
            .opened
            .port
            .send_copy(*request)
            .map_err(|_| HalError::new(ErrorKind::Transport, "cannot send the request"))?;
        Ok(PendingGoal { pending })
    }
}
