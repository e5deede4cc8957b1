//! The state stream's controller end: every cycle's record as a
//! [`api::StateSample`] on `P/controller/state`, for up to
//! [`api::ipc::stream::MAX_MONITORS`] monitors.
//!
//! The loop only copies the sample into a bounded lock-free queue (`rtrb`); a publisher
//! thread, not real-time, sends it. iceoryx2's send loans a block per sample and, when
//! a monitor has come or gone, opens or closes its connection (shared memory, heap):
//! none of that runs on the loop. A sample that finds the queue full is dropped and
//! counted; the monitors see it as a gap in `seq` as well.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use api::ipc::Services as _;
use api::ipc::stream::StatePublisher;
use api::message::NAME_BYTES;
use api::{JointState, StateSample};
use hal::MAX_AXES;
use hal::ipc::{IpcConfig, IpcError};
use hal::message::fixed_bytes;

use crate::cycle::CycleRecord;
use crate::runtime::Observer;

/// Samples the queue to the publisher thread holds.
const QUEUE: usize = 1024;

/// The loop's end of the state stream; the publisher thread stops when it is dropped.
#[derive(Debug)]
pub struct StateStream {
    queue: rtrb::Producer<StateSample>,
    names: [[u8; NAME_BYTES]; MAX_AXES],
    axes: usize,
    dropped: u64,
    seq: u64,
    quit: Arc<AtomicBool>,
    failed: Arc<AtomicU64>,
    handle: Option<JoinHandle<()>>,
}

impl StateStream {
    /// Opens the prefix's state service for publishing, on its own thread (refused if
    /// another controller publishes there).
    pub fn open(config: &IpcConfig, axis_names: &[&str]) -> Result<Self, IpcError> {
        let mut names = [[0; NAME_BYTES]; MAX_AXES];
        for (slot, name) in names.iter_mut().zip(axis_names) {
            *slot = fixed_bytes(name);
        }
        let (queue, mut samples) = rtrb::RingBuffer::<StateSample>::new(QUEUE);
        let quit = Arc::new(AtomicBool::new(false));
        let failed = Arc::new(AtomicU64::new(0));
        let (opened_tx, opened_rx) = std::sync::mpsc::channel();
        let (thread_quit, thread_failed, thread_config) =
            (Arc::clone(&quit), Arc::clone(&failed), config.clone());
        let handle = std::thread::Builder::new()
            .name("state-stream".into())
            .spawn(move || {
                // iceoryx2's ports stay on the thread that made them.
                let mut publisher = match StatePublisher::open(&thread_config) {
                    Ok(p) => {
                        let _ = opened_tx.send(Ok(()));
                        p
                    }
                    Err(e) => {
                        let _ = opened_tx.send(Err(e));
                        return;
                    }
                };
                loop {
                    let quitting = thread_quit.load(Ordering::Relaxed);
                    while let Ok(s) = samples.pop() {
                        if publisher.publish(&s).is_err() {
                            thread_failed.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    if quitting {
                        return;
                    }
                    std::thread::sleep(Duration::from_micros(500));
                }
            })
            .map_err(|e| IpcError::Service {
                service: config.state_service(),
                reason: format!("cannot start the publisher thread: {e}"),
            })?;
        let opened = opened_rx.recv().unwrap_or_else(|_| {
            Err(IpcError::Service {
                service: config.state_service(),
                reason: "the publisher thread ended at start".into(),
            })
        });
        let stream = Self {
            queue,
            names,
            axes: axis_names.len().min(MAX_AXES),
            dropped: 0,
            seq: 0,
            quit,
            failed,
            handle: Some(handle),
        };
        opened.map(|()| stream)
    }

    /// Samples handed to the publisher thread.
    pub fn published(&self) -> u64 {
        self.seq
    }

    /// Samples dropped because the queue to the publisher was full, and sends that
    /// failed.
    pub fn losses(&self) -> (u64, u64) {
        (self.dropped, self.failed.load(Ordering::Relaxed))
    }
}

impl Drop for StateStream {
    fn drop(&mut self) {
        self.quit.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

impl Observer for StateStream {
    fn cycle(&mut self, r: &CycleRecord, overruns: u64) {
        self.seq += 1;
        let mut s = StateSample {
            seq: self.seq,
            cycle: r.cycle,
            t_s: r.t_s,
            state: r.state.code(),
            axes: self.axes as u32,
            faults: r.faults,
            status: r.status,
            wake_latency_ns: r.timing.wake_latency_ns,
            compute_ns: r.timing.compute_ns,
            exchange_ns: r.timing.exchange_ns,
            overruns,
            ..StateSample::default()
        };
        for i in 0..self.axes {
            s.joint[i] = JointState {
                reference: r.reference[i],
                position: r.position[i],
                velocity: r.velocity[i],
                error: r.error[i],
                command: r.command[i],
                tde: r.tde[i],
                eps_hat: r.eps_hat[i],
                name: self.names[i],
            };
        }
        if self.queue.push(s).is_err() {
            self.dropped += 1;
        }
    }
}
