//! The controller's request-response services, each with one server (the controller's
//! command thread, never its loop) and up to [`MAX_CLIENTS`] clients (`tdcctl`, a
//! planner, a Python script):
//!
//! - `P/controller/command`: a client sends a [`GoalRequest`]; the server answers with a
//!   stream of [`GoalResponse`]s on the same request: `accepted` or `refused`, then the
//!   goal's end (`succeeded`, `aborted`, `preempted`, `stopped`).
//! - `P/controller/param`: a [`ParamRequest`] (get, set, status, reset, enable) gets
//!   one [`ParamResponse`].

use core::fmt::Debug;
use std::time::{Duration, Instant};

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::pending_response::PendingResponse;
use iceoryx2::port::client::Client;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::{PortFactory as _, ServiceName, ZeroCopySend};
use iceoryx2::service::port_factory::request_response::PortFactory;

use hal::ipc::endpoint::{Domain, Service, side_node};
use hal::ipc::{IpcConfig, IpcError};

use super::Services as _;
use crate::message::{GoalRequest, GoalResponse, ParamRequest, ParamResponse};
use hal::{ErrorKind, HalError};

/// Clients that may command one controller at once (per service).
pub const MAX_CLIENTS: usize = 4;

/// A request-response pair of this module: its service name and what its ports are
/// called in errors.
pub trait Pair: Debug + ZeroCopySend + Copy + 'static {
    type Response: Debug + ZeroCopySend + Copy + 'static;
    fn service(config: &IpcConfig) -> String;
    const NODE: &'static str;
}

impl Pair for GoalRequest {
    type Response = GoalResponse;
    fn service(config: &IpcConfig) -> String {
        config.command_service_name()
    }
    const NODE: &'static str = "tdc-command";
}

impl Pair for ParamRequest {
    type Response = ParamResponse;
    fn service(config: &IpcConfig) -> String {
        config.param_service()
    }
    const NODE: &'static str = "tdc-param";
}

type Factory<Q> = PortFactory<Service, Q, (), <Q as Pair>::Response, ()>;

/// A request being answered, held by the server until its goal ends.
pub type Active<Q> = ActiveRequest<Service, Q, (), <Q as Pair>::Response, ()>;
pub type ActiveGoal = Active<GoalRequest>;

struct Opened<Q: Pair, P> {
    port: P,
    service: Factory<Q>,
    _node: iceoryx2::node::Node<Service>,
    _domain: Domain,
}

fn open<Q: Pair, P>(
    config: &IpcConfig,
    node_name: &str,
    make: impl FnOnce(&Factory<Q>) -> Result<P, IpcError>,
) -> Result<Opened<Q, P>, IpcError> {
    let name = Q::service(config);
    let (node, domain) = side_node(config, node_name)?;
    let service = node
        .service_builder(&ServiceName::new(&name).map_err(|e| IpcError::Service {
            service: name.clone(),
            reason: format!("{e:?}"),
        })?)
        .request_response::<Q, Q::Response>()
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
        service,
        _node: node,
        _domain: domain,
    })
}

/// The controller's end (its command thread).
pub struct RequestServer<Q: Pair> {
    opened: Opened<Q, Server<Service, Q, (), Q::Response, ()>>,
}

pub type CommandServer = RequestServer<GoalRequest>;
pub type ParamServer = RequestServer<ParamRequest>;

impl<Q: Pair> Debug for RequestServer<Q> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RequestServer")
            .field("service", &self.opened.service.name())
            .finish_non_exhaustive()
    }
}

impl<Q: Pair> RequestServer<Q> {
    /// Opens (or creates) the service; refused if another controller serves it.
    pub fn open(config: &IpcConfig) -> Result<Self, IpcError> {
        let (service, prefix) = (Q::service(config), config.service_prefix.clone());
        let opened = open::<Q, _>(config, Q::NODE, |f| {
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
    pub fn receive(&self) -> Result<Option<Active<Q>>, HalError> {
        self.opened
            .port
            .receive()
            .map_err(|_| HalError::new(ErrorKind::Transport, "cannot receive a request"))
    }
}

/// Sends one response on a request being answered.
pub fn respond<Q: Pair>(request: &Active<Q>, response: &Q::Response) -> Result<(), HalError> {
    request
        .send_copy(*response)
        .map_err(|_| HalError::new(ErrorKind::Transport, "cannot send a response"))
}

/// A client's end (`tdcctl`).
pub struct RequestClient<Q: Pair> {
    opened: Opened<Q, Client<Service, Q, (), Q::Response, ()>>,
    prefix: String,
}

pub type CommandClient = RequestClient<GoalRequest>;
pub type ParamClient = RequestClient<ParamRequest>;

impl<Q: Pair> Debug for RequestClient<Q> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RequestClient")
            .field("prefix", &self.prefix)
            .finish_non_exhaustive()
    }
}

/// A sent request whose responses are awaited.
pub struct Pending<Q: Pair> {
    pending: PendingResponse<Service, Q, (), Q::Response, ()>,
}

pub type PendingGoal = Pending<GoalRequest>;

impl<Q: Pair> Debug for Pending<Q> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Pending").finish_non_exhaustive()
    }
}

impl<Q: Pair> Pending<Q> {
    /// The next response, waiting at most `timeout` (polled every millisecond); `None`
    /// on timeout.
    pub fn next(&self, timeout: Duration) -> Result<Option<Q::Response>, HalError> {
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

impl<Q: Pair> RequestClient<Q> {
    /// Opens the service as a client (at most [`MAX_CLIENTS`] at once).
    pub fn open(config: &IpcConfig) -> Result<Self, IpcError> {
        let service = Q::service(config);
        let opened = open::<Q, _>(config, "tdc-client", |f| {
            f.client_builder().create().map_err(|e| IpcError::Port {
                service,
                port: "client",
                reason: format!("{e:?}: at most {MAX_CLIENTS} clients at once"),
            })
        })?;
        Ok(Self {
            opened,
            prefix: config.service_prefix.clone(),
        })
    }

    /// Whether a controller serves the service.
    pub fn server_present(&self) -> bool {
        self.opened.service.dynamic_config().number_of_servers() > 0
    }

    /// Sends `request`.
    pub fn send(&self, request: &Q) -> Result<Pending<Q>, HalError> {
        let pending = self
            .opened
            .port
            .send_copy(*request)
            .map_err(|_| HalError::new(ErrorKind::Transport, "cannot send the request"))?;
        Ok(Pending { pending })
    }
}
