//! The cycle recorder: every cycle's [`CycleRecord`] goes through a lock-free bounded
//! SPSC queue (`rtrb`) to a writer thread that formats and writes it. The control
//! thread never formats, never blocks on I/O, never allocates.
//!
//! When the queue is full the [`Overflow`] policy decides: a lockstep run waits for the
//! writer (nothing is real time, nothing may be lost); a real-time run drops the record
//! and counts it, and the count is reported at the end. A loss is never hidden.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::cycle::CycleRecord;

/// What to do with a record when the queue is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Overflow {
    /// Wait for the writer (lockstep, offline runs).
    Wait,
    /// Drop the record and count it (real time).
    DropAndCount,
}

/// The control thread's end.
#[derive(Debug)]
pub struct RecordSink {
    producer: rtrb::Producer<CycleRecord>,
    overflow: Overflow,
    lost: u64,
    pushed: u64,
}

impl RecordSink {
    /// Hands one record to the writer. Never allocates; under `Wait` it spins and
    /// yields while the queue is full.
    pub fn push(&mut self, record: &CycleRecord) {
        let mut rec = *record;
        loop {
            match self.producer.push(rec) {
                Ok(()) => {
                    self.pushed += 1;
                    return;
                }
                Err(rtrb::PushError::Full(back)) => match self.overflow {
                    Overflow::DropAndCount => {
                        self.lost += 1;
                        return;
                    }
                    Overflow::Wait => {
                        rec = back;
                        std::thread::yield_now();
                    }
                },
            }
        }
    }

    /// Records dropped because the queue was full.
    pub fn lost(&self) -> u64 {
        self.lost
    }

    pub fn pushed(&self) -> u64 {
        self.pushed
    }
}

/// Column layout of a recording.
#[derive(Debug, Clone)]
pub struct Layout {
    pub axis_names: Vec<String>,
    /// Write the timing columns (real-time runs).
    pub timing: bool,
}

/// The writer thread's result.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WriterReport {
    pub rows: u64,
}

/// A running writer thread.
#[derive(Debug)]
pub struct Recorder {
    handle: JoinHandle<std::io::Result<WriterReport>>,
    path: PathBuf,
    written: Arc<AtomicU64>,
}

impl Recorder {
    /// Creates the file (errors here are start-up errors) and starts the writer thread.
    pub fn start(
        path: &Path,
        layout: Layout,
        capacity: usize,
        overflow: Overflow,
    ) -> std::io::Result<(RecordSink, Self)> {
        let file = File::create(path)?;
        let (producer, consumer) = rtrb::RingBuffer::new(capacity);
        let written = Arc::new(AtomicU64::new(0));
        let counter = Arc::clone(&written);
        let handle = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                write_csv(
                    consumer,
                    BufWriter::with_capacity(1 << 20, file),
                    &layout,
                    &counter,
                )
            })?;
        Ok((
            RecordSink {
                producer,
                overflow,
                lost: 0,
                pushed: 0,
            },
            Self {
                handle,
                path: path.to_owned(),
                written,
            },
        ))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Rows written so far.
    pub fn written(&self) -> u64 {
        self.written.load(Ordering::Relaxed)
    }

    /// Waits for the writer to drain the queue (drop the sink first) and flush.
    pub fn finish(self) -> std::io::Result<WriterReport> {
        self.handle
            .join()
            .unwrap_or_else(|_| Err(std::io::Error::other("recorder thread panicked")))
    }
}

fn write_csv(
    mut consumer: rtrb::Consumer<CycleRecord>,
    mut out: BufWriter<File>,
    layout: &Layout,
    written: &AtomicU64,
) -> std::io::Result<WriterReport> {
    write!(out, "cycle,t_s")?;
    for name in &layout.axis_names {
        write!(
            out,
            ",{name}_ref,{name}_pos,{name}_err,{name}_cmd,{name}_eps_hat"
        )?;
    }
    if layout.timing {
        write!(out, ",wake_latency_ns,compute_ns,exchange_ns,period_ns")?;
    }
    writeln!(out)?;
    let axes = layout.axis_names.len();
    let mut rows = 0u64;
    loop {
        match consumer.pop() {
            Ok(r) => {
                write!(out, "{},{}", r.cycle, r.t_s)?;
                for i in 0..axes {
                    write!(
                        out,
                        ",{},{},{},{},{}",
                        r.reference[i], r.position[i], r.error[i], r.command[i], r.eps_hat[i]
                    )?;
                }
                if layout.timing {
                    let t = r.timing;
                    write!(
                        out,
                        ",{},{},{},{}",
                        t.wake_latency_ns, t.compute_ns, t.exchange_ns, t.period_ns
                    )?;
                }
                writeln!(out)?;
                rows += 1;
                written.store(rows, Ordering::Relaxed);
            }
            Err(_) if consumer.is_abandoned() => {
                // The producer is gone; one last look for records pushed before it left.
                if consumer.is_empty() {
                    break;
                }
            }
            Err(_) => std::thread::sleep(Duration::from_micros(500)),
        }
    }
    out.flush()?;
    out.into_inner().map_err(|e| e.into_error())?.sync_all()?;
    Ok(WriterReport { rows })
}
