//! The controller's state stream: a publish-subscribe service `P/controller/state` with
//! one publisher (the controller's loop) and up to [`MAX_MONITORS`] subscribers.
//!
//! The loop never waits on a monitor: the service keeps no history and overwrites a
//! slow subscriber's oldest sample (iceoryx2's safe overflow), and the publisher sends
//! no event (monitors poll). A monitor learns what it missed from the gaps in the
//! samples' `seq` ([`StateMonitor::lost`]).

use core::fmt::Debug;
use std::time::{Duration, Instant};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use hal::ipc::endpoint::{Service, SideTopic, side_topic};
use hal::ipc::{IpcConfig, IpcError};

use super::Services as _;
use crate::message::StateSample;
use hal::{ErrorKind, HalError};

/// Monitors that may watch one controller at once.
pub const MAX_MONITORS: usize = 8;
/// Samples a monitor may fall behind before it loses the oldest.
const BUFFER: usize = 256;

type Opened<P> = SideTopic<StateSample, P>;

fn open<P>(
    config: &IpcConfig,
    node_name: &str,
    make: impl FnOnce(&PortFactory<Service, StateSample, ()>) -> Result<P, IpcError>,
) -> Result<Opened<P>, IpcError> {
    side_topic(
        config,
        config.state_service(),
        node_name,
        MAX_MONITORS,
        BUFFER,
        make,
    )
}

/// The controller's end: publishes one sample per cycle.
pub struct StatePublisher {
    opened: Opened<Publisher<Service, StateSample, ()>>,
    seq: u64,
}

impl Debug for StatePublisher {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("StatePublisher")
            .field("seq", &self.seq)
            .finish_non_exhaustive()
    }
}

impl StatePublisher {
    /// Opens (or creates) the state service of `config.service_prefix`. Fails with
    /// [`IpcError::Taken`] if another controller publishes there.
    pub fn open(config: &IpcConfig) -> Result<Self, IpcError> {
        let (service_name, prefix) = (config.state_service(), config.service_prefix.clone());
        let opened = open(config, "tdc-state", |service| {
            service
                .publisher_builder()
                .create()
                .map_err(|_| IpcError::Taken {
                    service: service_name,
                    role: "state publisher",
                    peer: "controller",
                    prefix,
                })
        })?;
        Ok(Self { opened, seq: 0 })
    }

    /// Publishes `sample` as it is (its `seq` is the caller's: 1, 2, 3… so that a
    /// monitor counts the gaps). Never waits: a monitor that is behind loses its oldest
    /// sample. iceoryx2 loans a heap block per sample and updates its connections when
    /// a monitor has come or gone: not for a real-time thread.
    pub fn publish(&mut self, sample: &StateSample) -> Result<(), HalError> {
        self.seq += 1;
        let s = *sample;
        let loaned = self
            .opened
            .port
            .loan_uninit()
            .map_err(|_| HalError::new(ErrorKind::Transport, "cannot loan a state sample"))?;
        loaned
            .write_payload(s)
            .send()
            .map(|_| ())
            .map_err(|_| HalError::new(ErrorKind::Transport, "cannot send a state sample"))
    }

    /// Samples published.
    pub fn published(&self) -> u64 {
        self.seq
    }
}

/// A monitor's end: reads the samples, counting those it missed.
pub struct StateMonitor {
    opened: Opened<Subscriber<Service, StateSample, ()>>,
    last_seq: Option<u64>,
    lost: u64,
}

impl Debug for StateMonitor {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("StateMonitor")
            .field("last_seq", &self.last_seq)
            .field("lost", &self.lost)
            .finish_non_exhaustive()
    }
}

impl StateMonitor {
    /// Subscribes to `config.service_prefix`'s state stream (created if no controller
    /// has yet). Refused once [`MAX_MONITORS`] watch.
    pub fn open(config: &IpcConfig) -> Result<Self, IpcError> {
        let service_name = config.state_service();
        let opened = open(config, "tdc-monitor", |service| {
            service
                .subscriber_builder()
                .create()
                .map_err(|e| IpcError::Port {
                    service: service_name,
                    port: "state monitor",
                    reason: format!("{e:?}: at most {MAX_MONITORS} monitors watch at once"),
                })
        })?;
        Ok(Self {
            opened,
            last_seq: None,
            lost: 0,
        })
    }

    /// The next sample, if one has come.
    pub fn try_next(&mut self) -> Result<Option<StateSample>, HalError> {
        let sample =
            self.opened.port.receive().map_err(|_| {
                HalError::new(ErrorKind::Transport, "cannot receive a state sample")
            })?;
        Ok(sample.map(|s| {
            let s = *s.payload();
            if let Some(last) = self.last_seq
                && s.seq > last + 1
            {
                self.lost += s.seq - last - 1;
            }
            self.last_seq = Some(s.seq);
            s
        }))
    }

    /// The newest sample waiting (older ones are read and counted, not returned), or
    /// `None` if none came within `timeout` (polled every millisecond).
    pub fn latest(&mut self, timeout: Duration) -> Result<Option<StateSample>, HalError> {
        let end = Instant::now() + timeout;
        loop {
            let mut newest = None;
            while let Some(s) = self.try_next()? {
                newest = Some(s);
            }
            if newest.is_some() || Instant::now() >= end {
                return Ok(newest);
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Samples missed since this monitor began (the gaps in `seq`).
    pub fn lost(&self) -> u64 {
        self.lost
    }
}
