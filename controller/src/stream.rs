//! The state stream's controller end: every cycle's record as a
//! [`hal::StateSample`] on `P/controller/state`, for any number of monitors up to
//! [`hal::ipc::stream::MAX_MONITORS`]. The loop never waits on them
//! ([`hal::ipc::stream`]); a failed send is counted, never retried.

use hal::ipc::stream::StatePublisher;
use hal::ipc::{IpcConfig, IpcError};
use hal::message::{NAME_BYTES, fixed_bytes};
use hal::{JointState, MAX_AXES, StateSample};

use crate::cycle::CycleRecord;
use crate::runtime::Observer;

/// Publishes the loop's cycles.
#[derive(Debug)]
pub struct StateStream {
    publisher: StatePublisher,
    names: [[u8; NAME_BYTES]; MAX_AXES],
    axes: usize,
    failed: u64,
}

impl StateStream {
    /// Opens the prefix's state service for publishing (refused if another controller
    /// publishes there).
    pub fn open(config: &IpcConfig, axis_names: &[&str]) -> Result<Self, IpcError> {
        let mut names = [[0; NAME_BYTES]; MAX_AXES];
        for (slot, name) in names.iter_mut().zip(axis_names) {
            *slot = fixed_bytes(name);
        }
        Ok(Self {
            publisher: StatePublisher::open(config)?,
            names,
            axes: axis_names.len().min(MAX_AXES),
            failed: 0,
        })
    }

    /// Samples published, and sends that failed.
    pub fn counts(&self) -> (u64, u64) {
        (self.publisher.published(), self.failed)
    }
}

impl Observer for StateStream {
    fn cycle(&mut self, r: &CycleRecord, overruns: u64) {
        let mut s = StateSample {
            cycle: r.cycle,
            t_s: r.t_s,
            state: r.state.code(),
            axes: self.axes as u32,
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
        if self.publisher.publish(&s).is_err() {
            self.failed += 1;
        }
    }
}
