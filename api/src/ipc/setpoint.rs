//! Streamed setpoints: a publish-subscribe service `P/controller/setpoint` with one
//! publisher (the planner streaming a STREAM goal's setpoints, see
//! [`GoalRequest::STREAM`](crate::GoalRequest::STREAM)) and one subscriber (the
//! controller's setpoint thread, which hands the newest to the loop through a lock-free
//! queue: the loop itself never touches the service).
//!
//! A second planner streaming at once is refused (one publisher). The service keeps no
//! history and overwrites the oldest setpoint of a slow subscriber: the newest wins.

use core::fmt::Debug;

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use hal::ipc::endpoint::{Service, SideTopic, side_topic};
use hal::ipc::{IpcConfig, IpcError};

use super::Services as _;
use crate::message::Setpoint;
use hal::{ErrorKind, HalError};

/// Setpoints the subscriber may fall behind before it loses the oldest.
const BUFFER: usize = 16;

type Opened<P> = SideTopic<Setpoint, P>;

fn open<P>(
    config: &IpcConfig,
    node_name: &str,
    make: impl FnOnce(&PortFactory<Service, Setpoint, ()>) -> Result<P, IpcError>,
) -> Result<Opened<P>, IpcError> {
    side_topic(
        config,
        config.setpoint_service(),
        node_name,
        1,
        BUFFER,
        make,
    )
}

/// The planner's end.
pub struct SetpointPublisher {
    opened: Opened<Publisher<Service, Setpoint, ()>>,
}

impl Debug for SetpointPublisher {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SetpointPublisher").finish_non_exhaustive()
    }
}

impl SetpointPublisher {
    /// Opens the setpoint service; refused while another planner streams.
    pub fn open(config: &IpcConfig) -> Result<Self, IpcError> {
        let (service, prefix) = (config.setpoint_service(), config.service_prefix.clone());
        let opened = open(config, "tdc-planner", |f| {
            f.publisher_builder().create().map_err(|_| IpcError::Taken {
                service,
                role: "setpoint publisher",
                peer: "planner",
                prefix,
            })
        })?;
        Ok(Self { opened })
    }

    pub fn publish(&self, setpoint: &Setpoint) -> Result<(), HalError> {
        self.opened
            .port
            .send_copy(*setpoint)
            .map(|_| ())
            .map_err(|_| HalError::new(ErrorKind::Transport, "cannot send a setpoint"))
    }
}

/// The controller's end (its setpoint thread).
pub struct SetpointSubscriber {
    opened: Opened<Subscriber<Service, Setpoint, ()>>,
}

impl Debug for SetpointSubscriber {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SetpointSubscriber").finish_non_exhaustive()
    }
}

impl SetpointSubscriber {
    /// Subscribes; refused if another controller takes this prefix's setpoints.
    pub fn open(config: &IpcConfig) -> Result<Self, IpcError> {
        let (service, prefix) = (config.setpoint_service(), config.service_prefix.clone());
        let opened = open(config, "tdc-setpoints", |f| {
            f.subscriber_builder()
                .create()
                .map_err(|_| IpcError::Taken {
                    service,
                    role: "setpoint subscriber",
                    peer: "controller",
                    prefix,
                })
        })?;
        Ok(Self { opened })
    }

    /// The next setpoint, if one has come.
    pub fn try_next(&self) -> Result<Option<Setpoint>, HalError> {
        self.opened
            .port
            .receive()
            .map(|s| s.map(|s| *s.payload()))
            .map_err(|_| HalError::new(ErrorKind::Transport, "cannot receive a setpoint"))
    }
}
