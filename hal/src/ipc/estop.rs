//! The emergency stop: an iceoryx2 event service `P/estop` that any process of the same
//! user can notify, and that both ends watch.
//!
//! Each end runs a watcher thread ([`EstopWatcher`]) that blocks on the event and
//! raises an `AtomicBool` the real-time loop reads every cycle: the loop itself makes
//! no system call for it. [`raise`] is what `controller --estop` calls.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use iceoryx2::prelude::ServiceName;

use super::endpoint::{Domain, Service, side_node};
use super::{IpcConfig, IpcError};

/// Processes that may hold a notifier of the e-stop at once.
const MAX_RAISERS: usize = 16;
/// The controller's and the drive's watchers, and room for a monitor.
const MAX_WATCHERS: usize = 4;

/// The e-stop's service, its node and the domain, dropped in this order (the last node
/// of a prefix to go removes the domain's segment).
struct Opened {
    service: iceoryx2::service::port_factory::event::PortFactory<Service>,
    _node: iceoryx2::node::Node<Service>,
    _domain: Domain,
}

fn open(config: &IpcConfig, node_name: &str) -> Result<Opened, IpcError> {
    let name = config.estop_service();
    let (node, domain) = side_node(config, node_name)?;
    let service = node
        .service_builder(&ServiceName::new(&name).map_err(|e| IpcError::Service {
            service: name.clone(),
            reason: format!("{e:?}"),
        })?)
        .event()
        .max_notifiers(MAX_RAISERS)
        .max_listeners(MAX_WATCHERS)
        .open_or_create()
        .map_err(|e| IpcError::Service {
            service: name.clone(),
            reason: format!("{e:?}"),
        })?;
    Ok(Opened {
        service,
        _node: node,
        _domain: domain,
    })
}

/// Raises the emergency stop on `config.service_prefix`: every watching controller and
/// drive goes to its safe output at once. Returns how many watchers were notified.
pub fn raise(config: &IpcConfig) -> Result<usize, IpcError> {
    config.validate()?;
    let opened = open(config, "tdc-estop")?;
    let notifier = opened
        .service
        .notifier_builder()
        .create()
        .map_err(|e| IpcError::Port {
            service: config.estop_service(),
            port: "notifier",
            reason: format!("{e:?}"),
        })?;
    let notified = notifier.notify().map_err(|e| IpcError::Port {
        service: config.estop_service(),
        port: "notifier",
        reason: format!("{e:?}"),
    });
    drop(notifier);
    drop(opened);
    notified
}

/// A thread that raises `flag` when the emergency stop is notified, until dropped.
#[derive(Debug)]
pub struct EstopWatcher {
    quit: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
}

impl EstopWatcher {
    /// Starts watching `config.service_prefix`'s e-stop; returns once the listener is
    /// attached, so that a stop raised from then on is seen.
    pub fn start(config: &IpcConfig, flag: Arc<AtomicBool>) -> Result<Self, IpcError> {
        config.validate()?;
        let config = config.clone();
        let quit = Arc::new(AtomicBool::new(false));
        let quit_flag = Arc::clone(&quit);
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let handle = std::thread::Builder::new()
            .name("estop-watch".into())
            .spawn(move || {
                // The ports are not Send: opened on this thread.
                let opened =
                    open(&config, "tdc-estop-watch").and_then(|opened| {
                        let listener = opened.service.listener_builder().create().map_err(|e| {
                            IpcError::Port {
                                service: config.estop_service(),
                                port: "listener",
                                reason: format!("{e:?}"),
                            }
                        })?;
                        Ok((listener, opened))
                    });
                let (listener, opened) = match opened {
                    Ok(o) => {
                        let _ = ready_tx.send(Ok(()));
                        o
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                while !quit_flag.load(Ordering::Relaxed) {
                    let mut raised = false;
                    let _ = listener.timed_wait(|_| raised = true, Duration::from_millis(50));
                    if raised {
                        flag.store(true, Ordering::SeqCst);
                    }
                }
                // The listener first, then the service, the node and the domain: the
                // last node of the prefix to go removes its segment.
                drop(listener);
                drop(opened);
            })
            .map_err(|e| IpcError::Node {
                prefix: String::new(),
                reason: format!("cannot start the e-stop watcher: {e}"),
            })?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Self {
                quit,
                handle: Some(handle),
            }),
            Ok(Err(e)) => {
                let _ = handle.join();
                Err(e)
            }
            Err(_) => {
                let _ = handle.join();
                Err(IpcError::Node {
                    prefix: String::new(),
                    reason: "the e-stop watcher ended before it listened".into(),
                })
            }
        }
    }
}

impl Drop for EstopWatcher {
    fn drop(&mut self) {
        self.quit.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}
