//! The iceoryx2 transport: both ends of the drive channels over zero-copy shared memory.
//!
//! Four services under one prefix `P`, each pub-sub service with an event service of
//! the same name beside it that wakes its receiver:
//!
//! | service              | publisher / notifier | subscriber / listener |
//! |----------------------|----------------------|-----------------------|
//! | `P/drive/command`    | the controller       | the drive             |
//! | `P/drive/feedback`   | the drive            | the controller        |
//!
//! Every service admits one publisher and one subscriber, keeps no history and is
//! created by whichever end comes first with the same settings; an end that finds a
//! service with other settings refuses it. So while a controller runs, no other process
//! can inject commands, and while a drive serves, no other process can answer in its
//! place. iceoryx2 creates the channels' shared memory mode 0600: only the same user
//! can join at all. The prefix also becomes iceoryx2's file prefix, so pairs on
//! different prefixes (and tests running in parallel) never see each other's nodes.
//!
//! Waiting is spin-then-block: a receiver first polls the subscriber for
//! [`IpcConfig::spin`] (the round trip is then that of shared memory, a few µs, when both
//! sides are busy), then blocks on the event service's listener (the CPU is free; the
//! wake-up across CPUs costs tens to hundreds of µs). Our code allocates nothing on
//! either end's per-message path; iceoryx2 0.10 itself allocates one small
//! reference-counted block per sent sample (`Publisher::loan_uninit`, which `send_copy`
//! uses too): one allocation and one free per message, `tests/ipc_alloc.rs`.
//!
//! - [`ControllerEnd`] implements [`DriveBackend`](crate::DriveBackend).
//! - [`DeviceEnd`] is the library API of a drive process: receive a command, send
//!   feedback, or [`DeviceEnd::serve`] a [`DeviceServer`] with a watchdog in lockstep or
//!   real time. `plant-sim` is its first user.
//!
//! iceoryx2's own signal handling is disabled on every node: the application owns
//! SIGINT/SIGTERM (with `ctrlc`) and shuts down by dropping the ends, which removes
//! every file it created.

use core::fmt::Debug;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::node::{Node, NodeBuilder, NodeState};
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::prelude::{
    CallbackProgression, FileName, NodeName, PortFactory as _, SemanticString as _, ServiceName,
    SignalHandlingMode, ZeroCopySend, ipc,
};
use iceoryx2::service::port_factory::{event, publish_subscribe};

use crate::backend::{DriveBackend, ErrorKind, HalError};
use crate::device::{Advance, DeviceServer, DriveDevice};
use crate::message::{DriveCommand, DriveFeedback, FAULT_WATCHDOG};

type Service = ipc::Service;

/// Samples a subscriber can hold before the oldest is overwritten. One is in flight in
/// lockstep; the slack absorbs a burst of handshakes or stale answers.
const BUFFER: usize = 4;

/// Where and how the two ends meet. Both ends must use the same prefix.
#[derive(Debug, Clone, PartialEq)]
pub struct IpcConfig {
    /// 1 to 48 characters of `[A-Za-z0-9_-]`.
    pub service_prefix: String,
    /// How long a receiver busy-polls before it blocks on the event.
    pub spin: Duration,
}

impl IpcConfig {
    /// Default spin: longer than a lockstep round trip across two busy CPUs, short
    /// enough that a real-time drive waiting 1 ms for its next command mostly sleeps.
    pub const DEFAULT_SPIN: Duration = Duration::from_micros(100);

    pub fn new(service_prefix: &str) -> Self {
        Self {
            service_prefix: service_prefix.to_owned(),
            spin: Self::DEFAULT_SPIN,
        }
    }

    /// `"<prefix>/drive/command"`.
    pub fn command_service(&self) -> String {
        format!("{}/drive/command", self.service_prefix)
    }

    /// `"<prefix>/drive/feedback"`.
    pub fn feedback_service(&self) -> String {
        format!("{}/drive/feedback", self.service_prefix)
    }

    /// The iceoryx2 file prefix of this pair: every file it creates in `/dev/shm` and in
    /// iceoryx2's root directory starts with it.
    pub fn file_prefix(&self) -> String {
        format!("tdc_{}_", self.service_prefix)
    }

    fn validate(&self) -> Result<(), IpcError> {
        let p = &self.service_prefix;
        if p.is_empty()
            || p.len() > 48
            || !p
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
        {
            return Err(IpcError::Prefix(p.clone()));
        }
        Ok(())
    }

    fn iceoryx_config(&self) -> Result<Config, IpcError> {
        // Defaults, not a config file found on the machine: both ends must agree.
        let mut config = Config::default();
        config.global.prefix = FileName::new(self.file_prefix().as_bytes())
            .map_err(|_| IpcError::Prefix(self.service_prefix.clone()))?;
        Ok(config)
    }
}

/// A start-up failure of an end. Each names the service prefix and what to do.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum IpcError {
    #[error("service prefix {0:?}: must be 1 to 48 characters of [A-Za-z0-9_-]")]
    Prefix(String),
    #[error("service prefix {prefix}: cannot create the iceoryx2 node: {reason}")]
    Node { prefix: String, reason: String },
    #[error("service {service}: cannot open or create it: {reason}")]
    Service { service: String, reason: String },
    #[error(
        "service {service} exists with other settings ({found}); it must admit exactly one \
         publisher and one subscriber and keep no history: refusing to use it"
    )]
    Incompatible { service: String, found: String },
    #[error(
        "service {service} already has its {role}: another {peer} is running on service prefix \
         {prefix}; stop it or choose another --service-prefix"
    )]
    Taken {
        service: String,
        role: &'static str,
        peer: &'static str,
        prefix: String,
    },
    #[error("service {service}: cannot create the {port}: {reason}")]
    Port {
        service: String,
        port: &'static str,
        reason: String,
    },
    #[error(
        "no drive answered on service prefix {prefix} within {timeout_s} s: is plant-sim \
         running with --service-prefix {prefix}?"
    )]
    NoDrive { prefix: String, timeout_s: f64 },
}

/// One end's four ports and the services behind them. Fields drop in order: ports
/// first, then services, then the node.
struct Endpoint<Out: Debug + ZeroCopySend + 'static, In: Debug + ZeroCopySend + 'static> {
    publisher: Publisher<Service, Out, ()>,
    subscriber: Subscriber<Service, In, ()>,
    notifier: Notifier<Service>,
    listener: Listener<Service>,
    out_service: publish_subscribe::PortFactory<Service, Out, ()>,
    in_service: publish_subscribe::PortFactory<Service, In, ()>,
    _out_event: event::PortFactory<Service>,
    _in_event: event::PortFactory<Service>,
    node: Node<Service>,
    // Declared after the node: dropped after it.
    _domain: Domain,
    spin: Duration,
    prefix: String,
}

/// The iceoryx2 domain of one prefix. iceoryx2 keeps a small persistent segment per
/// domain (a node counter for its ids) that no node removes; the last end to leave
/// the domain removes it, so that a stopped pair leaves nothing in `/dev/shm`.
struct Domain {
    config: Config,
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

impl<Out, In> Debug for Endpoint<Out, In>
where
    Out: Debug + ZeroCopySend + 'static,
    In: Debug + ZeroCopySend + 'static,
{
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Endpoint")
            .field("prefix", &self.prefix)
            .field("out", &self.out_service.name())
            .field("in", &self.in_service.name())
            .field("spin", &self.spin)
            .finish_non_exhaustive()
    }
}

/// Who an end is, for names and error messages.
#[derive(Clone, Copy)]
struct Role {
    node: &'static str,
    this: &'static str,
}

const CONTROLLER: Role = Role {
    node: "tdc-controller",
    this: "controller",
};
const DEVICE: Role = Role {
    node: "tdc-drive",
    this: "drive",
};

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

impl<Out, In> Endpoint<Out, In>
where
    Out: Debug + ZeroCopySend + Copy + 'static,
    In: Debug + ZeroCopySend + Copy + 'static,
{
    fn open(
        config: &IpcConfig,
        role: Role,
        out_name: &str,
        in_name: &str,
    ) -> Result<Self, IpcError> {
        config.validate()?;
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
            .map_err(|e| IpcError::Node {
                prefix: prefix.clone(),
                reason: format!("{e:?}"),
            })?;
        let out_service = open_pubsub::<Out>(&node, out_name)?;
        let in_service = open_pubsub::<In>(&node, in_name)?;
        let out_event = open_event(&node, out_name)?;
        let in_event = open_event(&node, in_name)?;
        // The publisher first: it is what a second controller (or drive) must not get.
        let publisher = out_service
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(|e| match e {
                PublisherCreateError::ExceedsMaxSupportedPublishers => IpcError::Taken {
                    service: out_name.to_owned(),
                    role: "publisher",
                    peer: role.this,
                    prefix: prefix.clone(),
                },
                e => IpcError::Port {
                    service: out_name.to_owned(),
                    port: "publisher",
                    reason: format!("{e:?}"),
                },
            })?;
        let subscriber = in_service
            .subscriber_builder()
            .buffer_size(BUFFER)
            .create()
            .map_err(|e| match e {
                SubscriberCreateError::ExceedsMaxSupportedSubscribers => IpcError::Taken {
                    service: in_name.to_owned(),
                    role: "subscriber",
                    peer: role.this,
                    prefix: prefix.clone(),
                },
                e => IpcError::Port {
                    service: in_name.to_owned(),
                    port: "subscriber",
                    reason: format!("{e:?}"),
                },
            })?;
        let notifier = out_event
            .notifier_builder()
            .create()
            .map_err(|e| IpcError::Port {
                service: format!("{out_name} (event)"),
                port: "notifier",
                reason: format!("{e:?}"),
            })?;
        let listener = in_event
            .listener_builder()
            .create()
            .map_err(|e| IpcError::Port {
                service: format!("{in_name} (event)"),
                port: "listener",
                reason: format!("{e:?}"),
            })?;
        Ok(Self {
            publisher,
            subscriber,
            notifier,
            listener,
            out_service,
            in_service,
            _out_event: out_event,
            _in_event: in_event,
            node,
            _domain: domain,
            spin: config.spin,
            prefix,
        })
    }

    /// Sends one message and wakes the peer. Returns the number of subscribers that got
    /// it (0: no peer). Allocation-free in our code.
    fn send(&self, value: &Out) -> Result<usize, HalError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|_| HalError::new(ErrorKind::Transport, "cannot loan a sample"))?;
        let delivered = sample
            .write_payload(*value)
            .send()
            .map_err(|_| HalError::new(ErrorKind::Transport, "cannot send the sample"))?;
        if delivered > 0 {
            self.notifier
                .notify()
                .map_err(|_| HalError::new(ErrorKind::Transport, "cannot notify the peer"))?;
        }
        Ok(delivered)
    }

    fn try_receive(&self) -> Result<Option<In>, HalError> {
        match self.subscriber.receive() {
            Ok(Some(sample)) => Ok(Some(*sample.payload())),
            Ok(None) => Ok(None),
            Err(_) => Err(HalError::new(ErrorKind::Transport, "cannot receive")),
        }
    }

    /// Waits for the next message until `deadline`: busy-polls for `spin` from `now` (a
    /// clock reading the caller just made), then blocks on the listener. Returns the
    /// message with a clock reading taken no earlier than one poll before it was seen
    /// (the loop's own: no extra clock read on the way), or `None` at the deadline.
    fn receive_until(
        &self,
        mut now: Instant,
        deadline: Instant,
    ) -> Result<Option<(In, Instant)>, HalError> {
        let spin_end = (now + self.spin).min(deadline);
        loop {
            if let Some(v) = self.try_receive()? {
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
                return Ok(self.try_receive()?.map(|v| (v, now)));
            }
            match self.listener.timed_wait(|_| {}, deadline - now) {
                Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                Err(_) => {
                    return Err(HalError::new(
                        ErrorKind::Transport,
                        "cannot wait on the event",
                    ));
                }
            }
            now = Instant::now();
            if let Some(v) = self.try_receive()? {
                return Ok(Some((v, now)));
            }
        }
    }

    /// Whether a live peer holds the other ends of both services. Removes the resources
    /// of dead peers on the way, so that a restarted peer can take their place. Not for
    /// the per-message path: it walks iceoryx2's node registry.
    fn peer_present(&self) -> bool {
        let mut alive = false;
        let own = *self.node.id();
        let _ = self.in_service.nodes(|state| {
            if let NodeState::Alive(view) = &state
                && *iceoryx2::node::NodeView::id(view) != own
            {
                alive = true;
            }
            CallbackProgression::Continue
        });
        let _ = self.in_service.try_cleanup_dead_nodes();
        let _ = self.out_service.try_cleanup_dead_nodes();
        alive
            && self.in_service.dynamic_config().number_of_publishers() > 0
            && self.out_service.dynamic_config().number_of_subscribers() > 0
    }

    /// Drops every message waiting in the subscriber.
    fn drain(&self) -> Result<u64, HalError> {
        let mut n = 0;
        while self.try_receive()?.is_some() {
            n += 1;
        }
        Ok(n)
    }
}

// -------------------------------------------------------------------------------------
// The controller's end
// -------------------------------------------------------------------------------------

/// The controller's end: a [`DriveBackend`] over shared memory.
///
/// Open it with [`ControllerEnd::open`], wait for a drive with
/// [`ControllerEnd::wait_for_drive`], then use it like any backend (the controller's
/// first exchange is the sync handshake; it waits up to the start-up timeout, later
/// exchanges up to the exchange timeout).
#[derive(Debug)]
pub struct ControllerEnd {
    ep: Endpoint<DriveCommand, DriveFeedback>,
    axes: usize,
    exchange_timeout: Duration,
    startup_timeout: Duration,
    discarded: u64,
}

impl ControllerEnd {
    /// Opens (or creates) the services of `config.service_prefix` and takes the command
    /// publisher. Fails with [`IpcError::Taken`] if another controller runs on the prefix.
    pub fn open(
        config: &IpcConfig,
        axes: usize,
        exchange_timeout: Duration,
        startup_timeout: Duration,
    ) -> Result<Self, IpcError> {
        let ep = Endpoint::open(
            config,
            CONTROLLER,
            &config.command_service(),
            &config.feedback_service(),
        )?;
        Ok(Self {
            ep,
            axes,
            exchange_timeout,
            startup_timeout,
            discarded: 0,
        })
    }

    /// Waits up to the start-up timeout until a live drive holds the subscriber of the
    /// command service and the publisher of the feedback service, so that the handshake
    /// command is delivered (without history a message sent before the peer subscribes
    /// is lost). `keep_waiting` is asked every few ms; `false` gives up early (Ctrl-C, a
    /// child drive process that exited).
    pub fn wait_for_drive(&self, mut keep_waiting: impl FnMut() -> bool) -> Result<(), IpcError> {
        let deadline = Instant::now() + self.startup_timeout;
        loop {
            if self.ep.peer_present() {
                return Ok(());
            }
            if Instant::now() >= deadline || !keep_waiting() {
                return Err(IpcError::NoDrive {
                    prefix: self.ep.prefix.clone(),
                    timeout_s: self.startup_timeout.as_secs_f64(),
                });
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Whether a live drive is attached (walks iceoryx2's registry: not per cycle).
    pub fn drive_present(&self) -> bool {
        self.ep.peer_present()
    }

    /// Feedback messages discarded because they did not answer the command waited for
    /// (stale or duplicate).
    pub fn discarded(&self) -> u64 {
        self.discarded
    }

    pub fn service_prefix(&self) -> &str {
        &self.ep.prefix
    }

    fn failure(&self, what: &'static str, gone: &'static str) -> HalError {
        if self.ep.peer_present() {
            HalError::new(ErrorKind::Timeout, what)
        } else {
            HalError::new(ErrorKind::PeerGone, gone)
        }
    }
}

impl DriveBackend for ControllerEnd {
    fn exchange(&mut self, command: &DriveCommand) -> Result<DriveFeedback, HalError> {
        let timeout = if command.is_sync() {
            // A new session: nothing from before it can be an answer.
            self.discarded += self.ep.drain()?;
            self.startup_timeout
        } else {
            self.exchange_timeout
        };
        if self.ep.send(command)? == 0 {
            return Err(self.failure(
                "no drive subscribes to the command service",
                "no drive subscribes to the command service",
            ));
        }
        // After the send: off the round trip's critical path.
        let mut now = Instant::now();
        let deadline = now + timeout;
        loop {
            match self.ep.receive_until(now, deadline)? {
                Some((fb, _)) if fb.answers_seq == command.seq => {
                    fb.check(self.axes, command.seq)
                        .map_err(|e| HalError::new(ErrorKind::Protocol(e), "drive feedback"))?;
                    return Ok(fb);
                }
                Some((_, t)) => {
                    self.discarded += 1;
                    now = t;
                }
                None => {
                    return Err(
                        self.failure("the drive did not answer in time", "the drive is gone")
                    );
                }
            }
        }
    }
}

// -------------------------------------------------------------------------------------
// The drive's end
// -------------------------------------------------------------------------------------

/// How a served device's time passes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// One control period per command, as fast as the controller sends.
    Lockstep,
    /// The real time between the controller's cycles, from the command stamps (the
    /// controller's absolute deadlines); the watchdog runs on `CLOCK_MONOTONIC`.
    Realtime,
}

/// How [`DeviceEnd::serve`] runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServeSettings {
    pub pacing: Pacing,
    /// No fresh command within this time while the controller had the drive enabled:
    /// the drive holds its safe output and reports `FAULT_WATCHDOG`. `None`: no watchdog.
    pub watchdog: Option<Duration>,
    /// How often the loop looks at the stop flag while no command comes.
    pub poll: Duration,
}

impl ServeSettings {
    pub fn new(pacing: Pacing, watchdog: Option<Duration>) -> Self {
        Self {
            pacing,
            watchdog,
            poll: Duration::from_millis(50),
        }
    }
}

/// What a [`DeviceEnd::serve`] run did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ServeReport {
    /// Commands answered (handshakes included).
    pub commands: u64,
    /// Handshakes, i.e. controller sessions begun.
    pub sessions: u64,
    /// Times the watchdog expired.
    pub watchdog_trips: u64,
}

/// The drive's end: the API of a drive-I/O process (or of `plant-sim`).
#[derive(Debug)]
pub struct DeviceEnd {
    ep: Endpoint<DriveFeedback, DriveCommand>,
}

impl DeviceEnd {
    /// Opens (or creates) the services of `config.service_prefix` and takes the feedback
    /// publisher. Fails with [`IpcError::Taken`] if another drive serves the prefix.
    pub fn open(config: &IpcConfig) -> Result<Self, IpcError> {
        let ep = Endpoint::open(
            config,
            DEVICE,
            &config.feedback_service(),
            &config.command_service(),
        )?;
        Ok(Self { ep })
    }

    pub fn service_prefix(&self) -> &str {
        &self.ep.prefix
    }

    /// The next command, waiting at most `timeout` (spin-then-block). `Ok(None)` on
    /// timeout. The command is not validated: pass it to [`DeviceServer::answer`] or
    /// check it with [`DriveCommand::check`].
    pub fn receive(&mut self, timeout: Duration) -> Result<Option<DriveCommand>, HalError> {
        Ok(self.receive_timed(timeout)?.map(|(c, _)| c))
    }

    /// [`receive`](Self::receive), with the (`CLOCK_MONOTONIC`) time the command was
    /// seen, to within one poll of the spin loop.
    pub fn receive_timed(
        &mut self,
        timeout: Duration,
    ) -> Result<Option<(DriveCommand, Instant)>, HalError> {
        let now = Instant::now();
        self.ep.receive_until(now, now + timeout)
    }

    /// Sends feedback and wakes the controller. `Ok(false)` if no controller listens.
    pub fn send(&mut self, feedback: &DriveFeedback) -> Result<bool, HalError> {
        Ok(self.ep.send(feedback)? > 0)
    }

    /// Whether a live controller is attached (walks iceoryx2's registry: not per cycle).
    pub fn controller_present(&self) -> bool {
        self.ep.peer_present()
    }

    /// Serves `server` until `stop` is raised: every command is answered by
    /// [`DeviceServer::answer`], advancing one period per command (lockstep) or by the
    /// real time between the controller's cycles, read from the command stamps (real
    /// time; the first command after a handshake advances one period). The watchdog runs while the last command enabled
    /// the drive. Allocation-free per command.
    pub fn serve<D: DriveDevice>(
        &mut self,
        server: &mut DeviceServer<D>,
        settings: &ServeSettings,
        stop: &AtomicBool,
    ) -> Result<ServeReport, HalError> {
        let mut report = ServeReport::default();
        let mut watch = Watch::default();
        while !stop.load(Ordering::Relaxed) {
            let wait = match watch.deadline(settings) {
                Some(d) => d
                    .saturating_duration_since(Instant::now())
                    .min(settings.poll),
                None => settings.poll,
            };
            let received = self.receive_timed(wait)?;
            let now = match received {
                Some((_, seen)) => seen,
                None => Instant::now(),
            };
            // Before a command that came too late, too: it must not be applied.
            if watch.deadline(settings).is_some_and(|d| now >= d) {
                report.watchdog_trips += u64::from(server.fault() & FAULT_WATCHDOG == 0);
                let elapsed = match (settings.pacing, watch.advanced_to) {
                    (Pacing::Realtime, Some(a)) => Some((now - a).as_secs_f64()),
                    _ => None,
                };
                server.watchdog_expired(elapsed);
                watch.watchdog_advanced_s += elapsed.unwrap_or(0.0);
                if elapsed.is_some() {
                    // The world keeps the wall clock under the safe output.
                    watch.advanced_to = Some(now);
                    watch.last_command = Some(now);
                } else {
                    watch.armed = false;
                }
            }
            let Some((command, _)) = received else {
                continue;
            };
            let advance = match (settings.pacing, watch.advanced_to) {
                (Pacing::Realtime, Some(t)) if !command.is_sync() => {
                    // Sample on the controller's period grid: its stamps are its
                    // absolute deadlines, so their difference is the real time between
                    // two cycles without the jitter of message delivery (which would
                    // read as acceleration noise in the law's differences). A drive with
                    // synchronised sampling (distributed clocks) behaves so. Time the
                    // watchdog already advanced is not advanced twice; a stamp that does
                    // not increase falls back to the wall clock.
                    let dt = match watch.last_stamp_ns {
                        Some(last) if command.stamp_ns > last => {
                            ((command.stamp_ns - last) as f64 * 1e-9 - watch.watchdog_advanced_s)
                                .max(0.0)
                        }
                        _ => (now - t).as_secs_f64(),
                    };
                    Advance::Elapsed(dt)
                }
                _ => Advance::Period,
            };
            let feedback = server.answer(&command, advance);
            self.send(&feedback)?;
            report.commands += 1;
            watch.last_command = Some(now);
            if command.is_sync() {
                report.sessions += 1;
                watch.advanced_to = None;
                watch.armed = false;
                watch.last_stamp_ns = None;
            } else {
                watch.advanced_to = Some(now);
                watch.armed = command.is_enabled();
                watch.last_stamp_ns = Some(command.stamp_ns);
            }
            watch.watchdog_advanced_s = 0.0;
        }
        Ok(report)
    }
}

/// The serve loop's clock: when the last command came, whether it armed the watchdog,
/// and until when the device's time has been advanced (real time; `None` right after a
/// handshake, whose next command advances one period).
#[derive(Debug, Default)]
struct Watch {
    last_command: Option<Instant>,
    armed: bool,
    advanced_to: Option<Instant>,
    /// Stamp of the last command (controller's clock, ns).
    last_stamp_ns: Option<u64>,
    /// Time advanced under the watchdog since the last command, s.
    watchdog_advanced_s: f64,
}

impl Watch {
    fn deadline(&self, settings: &ServeSettings) -> Option<Instant> {
        match (self.armed, settings.watchdog, self.last_command) {
            (true, Some(w), Some(t)) => Some(t + w),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::{CommandMode, FLAG_ENABLE, STATUS_ENABLED};
    use std::sync::Arc;

    use crate::device::tests::Integrator;

    fn prefix(name: &str) -> IpcConfig {
        IpcConfig::new(&format!("haltest-{name}-{}", std::process::id()))
    }

    fn serve(config: IpcConfig, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<ServeReport> {
        std::thread::spawn(move || {
            // iceoryx2's ipc ports are not Send: each end lives on the thread that opened it.
            let mut end = DeviceEnd::open(&config).expect("drive end");
            let mut server = DeviceServer::new(Integrator::default(), 0.001);
            let settings = ServeSettings::new(Pacing::Lockstep, None);
            end.serve(&mut server, &settings, &stop).expect("serve")
        })
    }

    #[test]
    fn exchange_answers_each_command_and_a_second_controller_is_refused() {
        let config = prefix("exchange");
        let stop = Arc::new(AtomicBool::new(false));
        let drive = serve(config.clone(), Arc::clone(&stop));
        let s = Duration::from_secs(5);
        let mut ctl = ControllerEnd::open(&config, 1, s, s).expect("controller end");
        ctl.wait_for_drive(|| true).expect("drive present");
        let fb = ctl
            .exchange(&DriveCommand::sync(0, CommandMode::Torque, 1))
            .expect("sync");
        assert_eq!(fb.answers_seq, 0);
        for seq in 1..=100 {
            let mut c = DriveCommand::zeroed(seq, seq * 1_000_000, CommandMode::Torque, 1);
            c.flags = FLAG_ENABLE;
            c.value[0] = 1.0;
            let fb = ctl.exchange(&c).expect("exchange");
            assert_eq!(fb.answers_seq, seq);
            assert_eq!(fb.status, STATUS_ENABLED);
            assert_eq!(fb.counts[0], seq as u32);
        }
        let second = ControllerEnd::open(&config, 1, s, s);
        assert!(
            matches!(
                second,
                Err(IpcError::Taken {
                    role: "publisher",
                    ..
                })
            ),
            "{second:?}"
        );
        stop.store(true, Ordering::Relaxed);
        let report = drive.join().expect("drive thread");
        assert_eq!(report.commands, 101);
        assert_eq!(report.sessions, 1);
    }

    #[test]
    fn realtime_serving_advances_by_the_command_stamps_not_by_message_arrival() {
        // Commands stamped 1 ms apart but sent at irregular wall-clock intervals: the
        // device must integrate exactly 1 ms per command, as a drive sampling on the
        // controller's period grid would.
        let config = prefix("stamps");
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let cfg = config.clone();
        let drive = std::thread::spawn(move || {
            let mut end = DeviceEnd::open(&cfg).expect("drive end");
            let mut server = DeviceServer::new(Integrator::default(), 0.001);
            let settings = ServeSettings::new(Pacing::Realtime, None);
            end.serve(&mut server, &settings, &flag).expect("serve");
            server.device().0
        });
        let s = Duration::from_secs(5);
        let mut ctl = ControllerEnd::open(&config, 1, s, s).expect("controller end");
        ctl.wait_for_drive(|| true).expect("drive present");
        ctl.exchange(&DriveCommand::sync(0, CommandMode::Torque, 1))
            .expect("sync");
        for seq in 1..=40u64 {
            // 0, 0.5, 1, …, 3 ms between sends.
            std::thread::sleep(Duration::from_micros((seq % 7) * 500));
            let mut c = DriveCommand::zeroed(seq, (seq - 1) * 1_000_000, CommandMode::Torque, 1);
            c.flags = FLAG_ENABLE;
            c.value[0] = 1.0;
            let fb = ctl.exchange(&c).expect("exchange");
            assert_eq!(fb.counts[0], seq as u32, "after {seq} commands");
        }
        stop.store(true, Ordering::Relaxed);
        let integral = drive.join().expect("drive thread");
        assert!((integral - 0.040).abs() < 1e-12, "{integral}");
    }

    #[test]
    fn a_missing_drive_is_named_with_the_prefix() {
        let config = prefix("missing");
        let ctl = ControllerEnd::open(
            &config,
            1,
            Duration::from_millis(50),
            Duration::from_millis(50),
        )
        .expect("controller end");
        let err = ctl.wait_for_drive(|| true).expect_err("no drive");
        let text = err.to_string();
        assert!(text.contains(&config.service_prefix), "{text}");
        assert!(text.contains("--service-prefix"), "{text}");
    }
}
