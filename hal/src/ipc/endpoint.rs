//! One end's ports: the per-cycle pair, the session pair, one notifier and one
//! listener, and the services and node behind them. Shared by both ends.
//!
//! Public for the services that sit beside the drive's under the same prefix (the
//! `api` crate's `P/controller/*` ports): [`side_node`], [`side_topic`] and the
//! [`Domain`] that removes the prefix's node counter when its last node goes.

use core::fmt::Debug;
use std::time::Instant;

use iceoryx2::config::Config;
use iceoryx2::node::{Node, NodeBuilder, NodeState};
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::prelude::{
    CallbackProgression, NodeName, PortFactory as _, ServiceName, SignalHandlingMode, ZeroCopySend,
    ipc,
};
use iceoryx2::service::port_factory::{event, publish_subscribe};

use super::{IpcConfig, IpcError};
use crate::backend::{ErrorKind, HalError};

pub type Service = ipc::Service;

/// Shortest wait handed to the listener; less is polled.
const SHORTEST_BLOCK: std::time::Duration = std::time::Duration::from_micros(50);

/// Samples a subscriber can hold before the oldest is overwritten. One is in flight in
/// lockstep; the slack absorbs a burst of handshakes or stale answers.
const BUFFER: usize = 4;

/// Who an end is, for names and error messages.
#[derive(Clone, Copy)]
pub(super) struct Role {
    pub node: &'static str,
    pub this: &'static str,
}

pub(super) const CONTROLLER: Role = Role {
    node: "tdc-controller",
    this: "controller",
};
pub(super) const DEVICE: Role = Role {
    node: "tdc-drive",
    this: "drive",
};

/// The names of the four services, from this end's point of view.
pub(super) struct Names {
    pub out: String,
    pub inp: String,
    pub session_out: String,
    pub session_in: String,
}

/// A publisher and the service behind it.
struct Tx<T: Debug + ZeroCopySend + 'static> {
    publisher: Publisher<Service, T, ()>,
    service: publish_subscribe::PortFactory<Service, T, ()>,
}

/// A subscriber and the service behind it.
struct Rx<T: Debug + ZeroCopySend + 'static> {
    subscriber: Subscriber<Service, T, ()>,
    service: publish_subscribe::PortFactory<Service, T, ()>,
}

/// One end. Fields drop in order: ports first, then services, then the node, then the
/// domain.
pub(super) struct Endpoint<Out, In, SOut, SIn>
where
    Out: Debug + ZeroCopySend + 'static,
    In: Debug + ZeroCopySend + 'static,
    SOut: Debug + ZeroCopySend + 'static,
    SIn: Debug + ZeroCopySend + 'static,
{
    out: Tx<Out>,
    inp: Rx<In>,
    session_out: Tx<SOut>,
    session_in: Rx<SIn>,
    notifier: Notifier<Service>,
    listener: Listener<Service>,
    /// The listener's socket, for `ppoll` (valid while `listener` lives: it is never
    /// used after the endpoint is dropped).
    listener_fd: i32,
    _out_event: event::PortFactory<Service>,
    _in_event: event::PortFactory<Service>,
    node: Node<Service>,
    // Declared after the node: dropped after it.
    _domain: Domain,
    pub spin: std::time::Duration,
    pub prefix: String,
}

/// The iceoryx2 domain of one prefix. iceoryx2 keeps a small persistent segment per
/// domain (a node counter for its ids) that no node removes; the last end to leave
/// the domain removes it, so that a stopped pair leaves nothing in `/dev/shm`.
pub struct Domain {
    pub config: Config,
}

/// A node of its own on `config`'s prefix, for the side services (the e-stop, the
/// state stream, the goal service): the prefix checked, the files checked, signal
/// handling left to the process. Keep the node before the domain in the owner (the
/// domain must drop last).
pub fn side_node(config: &IpcConfig, node_name: &str) -> Result<(Node<Service>, Domain), IpcError> {
    config.validate()?;
    config.check_files()?;
    let domain = Domain {
        config: config.iceoryx_config()?,
    };
    let node = NodeBuilder::new()
        .name(&NodeName::new(node_name).map_err(|e| IpcError::Node {
            prefix: config.service_prefix.clone(),
            reason: format!("{e:?}"),
        })?)
        .config(&domain.config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Service>()
        .map_err(|e| config.node_error(e))?;
    Ok((node, domain))
}

/// A side publish-subscribe service (the state stream, the setpoints) with its port,
/// on a node of its own: port, service, node and domain, dropped in this order.
pub struct SideTopic<T: Debug + ZeroCopySend + 'static, P> {
    pub port: P,
    pub _service: publish_subscribe::PortFactory<Service, T, ()>,
    _node: Node<Service>,
    _domain: Domain,
}

/// Opens (or creates) the side topic `name` with one publisher, `subscribers`
/// subscribers, no history, a buffer of `buffer` per subscriber whose oldest sample is
/// overwritten (the publisher never waits), one borrowed sample at a time; a service
/// made by someone else with other settings is refused. `make` creates the port.
pub fn side_topic<T: Debug + ZeroCopySend + 'static, P>(
    config: &IpcConfig,
    name: String,
    node_name: &str,
    subscribers: usize,
    buffer: usize,
    make: impl FnOnce(&publish_subscribe::PortFactory<Service, T, ()>) -> Result<P, IpcError>,
) -> Result<SideTopic<T, P>, IpcError> {
    let (node, domain) = side_node(config, node_name)?;
    let service = node
        .service_builder(&ServiceName::new(&name).map_err(|e| IpcError::Service {
            service: name.clone(),
            reason: format!("{e:?}"),
        })?)
        .publish_subscribe::<T>()
        .max_publishers(1)
        .max_subscribers(subscribers)
        .history_size(0)
        .subscriber_max_buffer_size(buffer)
        .subscriber_max_borrowed_samples(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| IpcError::Service {
            service: name.clone(),
            reason: format!("{e:?}"),
        })?;
    let c = service.static_config();
    if c.max_publishers() != 1
        || c.max_subscribers() != subscribers
        || c.history_size() != 0
        || c.subscriber_max_buffer_size() != buffer
        || !c.has_safe_overflow()
    {
        // Made by someone else with room for a second publisher, history delivered on
        // the publisher's send, or a publisher blocked by a full subscriber: refused.
        return Err(IpcError::Incompatible {
            service: name,
            found: format!(
                "max_publishers {}, max_subscribers {}, history_size {}, buffer {}, safe \
                 overflow {}",
                c.max_publishers(),
                c.max_subscribers(),
                c.history_size(),
                c.subscriber_max_buffer_size(),
                c.has_safe_overflow()
            ),
        });
    }
    let port = make(&service)?;
    Ok(SideTopic {
        port,
        _service: service,
        _node: node,
        _domain: domain,
    })
}

impl Debug for Domain {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Domain")
            .field("prefix", &self.config.global.prefix)
            .finish()
    }
}

impl<T: Debug + ZeroCopySend + 'static, P> Debug for SideTopic<T, P> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SideTopic")
            .field("service", &self._service.name())
            .finish_non_exhaustive()
    }
}

impl Drop for Domain {
    fn drop(&mut self) {
        let mut nodes = 0;
        if Node::<Service>::list(&self.config, |_| {
            nodes += 1;
            CallbackProgression::Stop
        })
        .is_ok()
            && nodes == 0
        {
            // SAFETY: the segment only seeds node ids while a node is being created; no
            // node exists in this domain now. A node created concurrently recreates it
            // with the counter at zero, and its id stays unique because iceoryx2 joins
            // the counter with the process id and the creation time. (A hidden API of
            // iceoryx2 0.10, pinned by Cargo.lock.)
            let _ =
                unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Service>(&self.config) };
        }
    }
}

impl<Out, In, SOut, SIn> Debug for Endpoint<Out, In, SOut, SIn>
where
    Out: Debug + ZeroCopySend + 'static,
    In: Debug + ZeroCopySend + 'static,
    SOut: Debug + ZeroCopySend + 'static,
    SIn: Debug + ZeroCopySend + 'static,
{
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Endpoint")
            .field("prefix", &self.prefix)
            .field("out", &self.out.service.name())
            .field("in", &self.inp.service.name())
            .field("spin", &self.spin)
            .finish_non_exhaustive()
    }
}

fn service_name(name: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(name).map_err(|e| IpcError::Service {
        service: name.to_owned(),
        reason: format!("invalid service name: {e:?}"),
    })
}

fn open_pubsub<T: Debug + ZeroCopySend + 'static>(
    node: &Node<Service>,
    name: &str,
) -> Result<publish_subscribe::PortFactory<Service, T, ()>, IpcError> {
    let service = node
        .service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .max_publishers(1)
        .max_subscribers(1)
        .history_size(0)
        .subscriber_max_buffer_size(BUFFER)
        .subscriber_max_borrowed_samples(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| IpcError::Service {
            service: name.to_owned(),
            reason: format!("{e:?}"),
        })?;
    // Opening checks only "at least": a service made by someone else with room for more
    // publishers would let a third process inject messages. Refuse it.
    let c = service.static_config();
    if c.max_publishers() != 1 || c.max_subscribers() != 1 || c.history_size() != 0 {
        return Err(IpcError::Incompatible {
            service: name.to_owned(),
            found: format!(
                "max_publishers {}, max_subscribers {}, history_size {}",
                c.max_publishers(),
                c.max_subscribers(),
                c.history_size()
            ),
        });
    }
    Ok(service)
}

fn open_event(node: &Node<Service>, name: &str) -> Result<event::PortFactory<Service>, IpcError> {
    node.service_builder(&service_name(name)?)
        .event()
        .max_notifiers(1)
        .max_listeners(1)
        .open_or_create()
        .map_err(|e| IpcError::Service {
            service: format!("{name} (event)"),
            reason: format!("{e:?}"),
        })
}

fn tx<T: Debug + ZeroCopySend + 'static>(
    node: &Node<Service>,
    name: &str,
    role: Role,
    prefix: &str,
) -> Result<Tx<T>, IpcError> {
    let service = open_pubsub::<T>(node, name)?;
    let publisher = service
        .publisher_builder()
        .max_loaned_samples(1)
        .create()
        .map_err(|e| match e {
            PublisherCreateError::ExceedsMaxSupportedPublishers => IpcError::Taken {
                service: name.to_owned(),
                role: "publisher",
                peer: role.this,
                prefix: prefix.to_owned(),
            },
            e => IpcError::Port {
                service: name.to_owned(),
                port: "publisher",
                reason: format!("{e:?}"),
            },
        })?;
    Ok(Tx { publisher, service })
}

fn rx<T: Debug + ZeroCopySend + 'static>(
    node: &Node<Service>,
    name: &str,
    role: Role,
    prefix: &str,
) -> Result<Rx<T>, IpcError> {
    let service = open_pubsub::<T>(node, name)?;
    let subscriber = service
        .subscriber_builder()
        .buffer_size(BUFFER)
        .create()
        .map_err(|e| match e {
            SubscriberCreateError::ExceedsMaxSupportedSubscribers => IpcError::Taken {
                service: name.to_owned(),
                role: "subscriber",
                peer: role.this,
                prefix: prefix.to_owned(),
            },
            e => IpcError::Port {
                service: name.to_owned(),
                port: "subscriber",
                reason: format!("{e:?}"),
            },
        })?;
    Ok(Rx {
        subscriber,
        service,
    })
}

fn send_on<T: Debug + ZeroCopySend + Copy + 'static>(
    tx: &Tx<T>,
    value: &T,
) -> Result<usize, HalError> {
    let sample = tx
        .publisher
        .loan_uninit()
        .map_err(|_| HalError::new(ErrorKind::Transport, "cannot loan a sample"))?;
    sample
        .write_payload(*value)
        .send()
        .map_err(|_| HalError::new(ErrorKind::Transport, "cannot send the sample"))
}

fn receive_on<T: Debug + ZeroCopySend + Copy + 'static>(rx: &Rx<T>) -> Result<Option<T>, HalError> {
    match rx.subscriber.receive() {
        Ok(Some(sample)) => Ok(Some(*sample.payload())),
        Ok(None) => Ok(None),
        Err(_) => Err(HalError::new(ErrorKind::Transport, "cannot receive")),
    }
}

/// A message from either of an end's subscribers.
pub(super) enum Incoming<In, SIn> {
    Cycle(In),
    Session(SIn),
}

impl<Out, In, SOut, SIn> Endpoint<Out, In, SOut, SIn>
where
    Out: Debug + ZeroCopySend + Copy + 'static,
    In: Debug + ZeroCopySend + Copy + 'static,
    SOut: Debug + ZeroCopySend + Copy + 'static,
    SIn: Debug + ZeroCopySend + Copy + 'static,
{
    pub fn open(config: &IpcConfig, role: Role, names: &Names) -> Result<Self, IpcError> {
        config.validate()?;
        config.check_files()?;
        let prefix = config.service_prefix.clone();
        let node_name = NodeName::new(role.node).map_err(|e| IpcError::Node {
            prefix: prefix.clone(),
            reason: format!("{e:?}"),
        })?;
        let domain = Domain {
            config: config.iceoryx_config()?,
        };
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&domain.config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Service>()
            .map_err(|e| config.node_error(e))?;
        // The per-cycle publisher first: it is what a second controller (or drive) must
        // not get.
        let out = tx::<Out>(&node, &names.out, role, &prefix)?;
        let inp = rx::<In>(&node, &names.inp, role, &prefix)?;
        let session_out = tx::<SOut>(&node, &names.session_out, role, &prefix)?;
        let session_in = rx::<SIn>(&node, &names.session_in, role, &prefix)?;
        let out_event = open_event(&node, &names.out)?;
        let in_event = open_event(&node, &names.inp)?;
        let notifier = out_event
            .notifier_builder()
            .create()
            .map_err(|e| IpcError::Port {
                service: format!("{} (event)", names.out),
                port: "notifier",
                reason: format!("{e:?}"),
            })?;
        let listener = in_event
            .listener_builder()
            .create()
            .map_err(|e| IpcError::Port {
                service: format!("{} (event)", names.inp),
                port: "listener",
                reason: format!("{e:?}"),
            })?;
        // SAFETY: the descriptor is only read, never closed, and only while `listener`
        // (owned by the same struct) lives.
        let listener_fd = unsafe {
            iceoryx2::prelude::FileDescriptorBased::file_descriptor(&listener).native_handle()
        };
        Ok(Self {
            out,
            inp,
            session_out,
            session_in,
            notifier,
            listener,
            listener_fd,
            _out_event: out_event,
            _in_event: in_event,
            node,
            _domain: domain,
            spin: config.spin,
            prefix,
        })
    }

    fn notify(&self, delivered: usize) -> Result<usize, HalError> {
        if delivered > 0 {
            self.notifier
                .notify()
                .map_err(|_| HalError::new(ErrorKind::Transport, "cannot notify the peer"))?;
        }
        Ok(delivered)
    }

    /// Sends one per-cycle message and wakes the peer. Returns the number of
    /// subscribers that got it (0: no peer). Allocation-free in our code.
    pub fn send(&self, value: &Out) -> Result<usize, HalError> {
        let delivered = send_on(&self.out, value)?;
        self.notify(delivered)
    }

    /// Sends one session message and wakes the peer.
    pub fn send_session(&self, value: &SOut) -> Result<usize, HalError> {
        let delivered = send_on(&self.session_out, value)?;
        self.notify(delivered)
    }

    pub fn try_receive(&self) -> Result<Option<In>, HalError> {
        receive_on(&self.inp)
    }

    pub fn try_receive_session(&self) -> Result<Option<SIn>, HalError> {
        receive_on(&self.session_in)
    }

    /// A per-cycle message first (the one polled for every period), then a session
    /// one (a handshake that comes with a command pending is answered after it).
    pub fn try_receive_any(&self) -> Result<Option<Incoming<In, SIn>>, HalError> {
        if let Some(c) = self.try_receive()? {
            return Ok(Some(Incoming::Cycle(c)));
        }
        Ok(self.try_receive_session()?.map(Incoming::Session))
    }

    /// Blocks on the listener until a notification or `deadline`.
    pub fn block_until(&self, now: Instant, deadline: Instant) -> Result<(), HalError> {
        if now >= deadline {
            return Ok(());
        }
        // Not the listener's own timed wait: iceoryx2 0.10 hands its timeout to
        // SO_RCVTIMEO, which the kernel counts in timer ticks (a 5 ms wait took 11 ms
        // here) and reads a timeout truncated to 0 µs as "for ever". `ppoll` on the
        // listener's socket sleeps on a high-resolution timer; the notification is then
        // taken without blocking. What is left under SHORTEST_BLOCK is polled away by
        // the caller's loop.
        let timeout = deadline - now;
        if timeout < SHORTEST_BLOCK {
            core::hint::spin_loop();
            return Ok(());
        }
        // First take a notification already signalled. iceoryx2's notifier sends no
        // datagram while the listener is marked notified, and a take can swallow a
        // datagram sent between its clearing of the mark and its emptying of the
        // socket, leaving the mark set over an empty socket: `ppoll` would then never
        // wake. This take clears such a mark (and reports its event); after it, a new
        // notification sends a datagram that `ppoll` sees.
        let mut signalled = false;
        match self.listener.try_wait(|_| signalled = true) {
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
            Err(_) => {
                return Err(HalError::new(ErrorKind::Transport, "cannot take the event"));
            }
        }
        if signalled {
            return Ok(());
        }
        let mut fd = libc::pollfd {
            fd: self.listener_fd,
            events: libc::POLLIN,
            revents: 0,
        };
        let ts = libc::timespec {
            tv_sec: timeout.as_secs() as libc::time_t,
            tv_nsec: libc::c_long::from(timeout.subsec_nanos() as i32),
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask.
        let n = unsafe { libc::ppoll(&mut fd, 1, &ts, core::ptr::null()) };
        if n < 0 && std::io::Error::last_os_error().raw_os_error() != Some(libc::EINTR) {
            return Err(HalError::new(
                ErrorKind::Transport,
                "cannot wait on the event",
            ));
        }
        if n > 0 && fd.revents & (libc::POLLERR | libc::POLLNVAL | libc::POLLHUP) != 0 {
            return Err(HalError::new(
                ErrorKind::Transport,
                "the event socket failed",
            ));
        }
        if n > 0 {
            match self.listener.try_wait(|_| {}) {
                Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                Err(_) => {
                    return Err(HalError::new(ErrorKind::Transport, "cannot take the event"));
                }
            }
        }
        Ok(())
    }

    /// Consumes notifications already received, so that the next block waits for a
    /// new one. Off the critical path: after the answer is sent.
    pub fn drain_notifications(&self) {
        let _ = self.listener.try_wait(|_| {});
    }

    /// Waits for the next message (of either kind, by `receive`) until `deadline`:
    /// busy-polls for `spin` from `now` (a clock reading the caller just made), then
    /// blocks on the listener. Returns the message with a clock reading taken no
    /// earlier than one poll before it was seen (the loop's own: no extra clock read on
    /// the way), or `None` at the deadline.
    pub fn wait_for<T>(
        &self,
        mut now: Instant,
        deadline: Instant,
        spin: std::time::Duration,
        mut receive: impl FnMut(&Self) -> Result<Option<T>, HalError>,
    ) -> Result<Option<(T, Instant)>, HalError> {
        let spin_end = (now + spin).min(deadline);
        loop {
            if let Some(v) = receive(self)? {
                return Ok(Some((v, now)));
            }
            now = Instant::now();
            if now >= spin_end {
                break;
            }
            core::hint::spin_loop();
        }
        loop {
            if now >= deadline {
                // One last look: the message may have come with the deadline.
                return Ok(receive(self)?.map(|v| (v, now)));
            }
            self.block_until(now, deadline)?;
            now = Instant::now();
            if let Some(v) = receive(self)? {
                return Ok(Some((v, now)));
            }
        }
    }

    /// Whether a live peer holds the other ends of the services. Removes the resources
    /// of dead peers on the way, so that a restarted peer can take their place. Not for
    /// the per-message path: it walks iceoryx2's node registry.
    pub fn peer_present(&self) -> bool {
        let mut alive = false;
        let own = *self.node.id();
        let _ = self.inp.service.nodes(|state| {
            if let NodeState::Alive(view) = &state
                && *iceoryx2::node::NodeView::id(view) != own
            {
                alive = true;
            }
            CallbackProgression::Continue
        });
        let _ = self.inp.service.try_cleanup_dead_nodes();
        let _ = self.out.service.try_cleanup_dead_nodes();
        let _ = self.session_in.service.try_cleanup_dead_nodes();
        let _ = self.session_out.service.try_cleanup_dead_nodes();
        alive
            && self.inp.service.dynamic_config().number_of_publishers() > 0
            && self.out.service.dynamic_config().number_of_subscribers() > 0
            && self
                .session_in
                .service
                .dynamic_config()
                .number_of_publishers()
                > 0
            && self
                .session_out
                .service
                .dynamic_config()
                .number_of_subscribers()
                > 0
    }

    /// Drops every message waiting in both subscribers.
    pub fn drain(&self) -> Result<u64, HalError> {
        let mut n = 0;
        while self.try_receive()?.is_some() {
            n += 1;
        }
        while self.try_receive_session()?.is_some() {
            n += 1;
        }
        Ok(n)
    }
}
