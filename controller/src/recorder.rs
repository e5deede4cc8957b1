//! The cycle recorder: every cycle's [`CycleRecord`] goes through a lock-free bounded
//! SPSC queue (`rtrb`) to a writer thread that formats and writes it, as CSV or as MCAP
//! ([`Format`], chosen by the file name). The control
//! thread never formats, never blocks on I/O, never allocates.
//!
//! When the queue is full the [`Overflow`] policy decides: a lockstep run waits for the
//! writer (nothing is real time, nothing may be lost); a real-time run drops the record
//! and counts it, and the count is reported at the end. A loss is never hidden.
//!
//! A recording survives a crash of the process: the writer hands what it has to the
//! kernel at least every [`FLUSH_EVERY`] (a killed run loses at most that much), for
//! MCAP by closing the open chunk (so chunks hold at most 0.1 s; a killed run's file
//! lacks only its index, which readers stream past and `mcap recover` rebuilds). A writer that fails (disk full, an I/O error) marks
//! the recording failed at once: the loop sees it on its next push
//! ([`RecordSink::writer_failed`]) and stops the run, and a waiting push gives up
//! instead of waiting for ever.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Longest time rows stay in the writer's buffer before they are handed to the kernel.
pub const FLUSH_EVERY: Duration = Duration::from_millis(100);

/// MCAP chunk size, bytes: about 0.1 s of 1 kHz records per chunk.
const MCAP_CHUNK_BYTES: u64 = 48 * 1024;

use crate::cycle::CycleRecord;
use crate::supervisor::Transition;

/// What goes through the queue: a cycle, or a transition of the supervisor (in the
/// order they happened).
// Both are `Copy` and fixed-size; boxing would allocate on the loop.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy)]
pub enum Entry {
    Cycle(CycleRecord),
    Transition(Transition),
    Note(Note),
}

/// Bytes of a [`Note`]'s text.
pub const NOTE_BYTES: usize = 2 * api::message::ARG_BYTES + 32;

/// A parameter set online, where it took effect: `key=value (was old)`.
#[derive(Debug, Clone, Copy)]
pub struct Note {
    pub cycle: u64,
    pub t_s: f64,
    pub text: [u8; NOTE_BYTES],
}

impl Note {
    pub fn new(text: &str) -> Self {
        Self {
            cycle: 0,
            t_s: 0.0,
            text: hal::message::fixed_bytes(text),
        }
    }

    pub fn text(&self) -> &str {
        hal::message::fixed_str(&self.text)
    }
}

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
    producer: rtrb::Producer<Entry>,
    overflow: Overflow,
    lost: u64,
    lost_transitions: u64,
    pushed: u64,
    failed: Arc<AtomicBool>,
}

impl RecordSink {
    /// Hands one record to the writer. Never allocates; under `Wait` it spins and
    /// yields while the queue is full, and gives up if the writer has failed.
    pub fn push(&mut self, record: &CycleRecord) {
        match self.push_entry(Entry::Cycle(*record)) {
            Some(true) => self.pushed += 1,
            Some(false) => self.lost += 1,
            // The writer is gone: a recording failure, reported as such.
            None => {}
        }
    }

    /// Hands a transition of the supervisor to the writer, as [`push`](Self::push)
    /// (a dropped one is counted apart from the cycles).
    pub fn push_transition(&mut self, transition: &Transition) {
        if self.push_entry(Entry::Transition(*transition)) == Some(false) {
            self.lost_transitions += 1;
        }
    }

    /// Hands a parameter change to the writer, as [`push_transition`](Self::push_transition).
    pub fn push_note(&mut self, note: &Note) {
        if self.push_entry(Entry::Note(*note)) == Some(false) {
            self.lost_transitions += 1;
        }
    }

    /// `Some(true)`: queued; `Some(false)`: dropped, the queue full; `None`: the writer
    /// has failed.
    fn push_entry(&mut self, entry: Entry) -> Option<bool> {
        let mut rec = entry;
        loop {
            match self.producer.push(rec) {
                Ok(()) => return Some(true),
                Err(rtrb::PushError::Full(back)) => match self.overflow {
                    Overflow::DropAndCount => return Some(false),
                    Overflow::Wait if self.writer_failed() => return None,
                    Overflow::Wait => {
                        rec = back;
                        std::thread::yield_now();
                    }
                },
            }
        }
    }

    /// Whether the writer has failed (one atomic load: the loop asks every cycle).
    pub fn writer_failed(&self) -> bool {
        self.failed.load(Ordering::Relaxed)
    }

    /// Cycle records dropped because the queue was full.
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// Supervisor transitions dropped because the queue was full (they are in the
    /// summary all the same).
    pub fn lost_transitions(&self) -> u64 {
        self.lost_transitions
    }

    pub fn pushed(&self) -> u64 {
        self.pushed
    }
}

/// Column layout of a recording, and what an MCAP file says of its run.
#[derive(Debug, Clone, Default)]
pub struct Layout {
    pub axis_names: Vec<String>,
    /// Write the timing columns (real-time runs).
    pub timing: bool,
    /// MCAP: the wall clock (CLOCK_REALTIME, ns since the epoch) at the run's t = 0, set
    /// by the loop's thread just before its first cycle (zero: the recording's start);
    /// log times are this plus the run's own time (`t_s` stays in every payload).
    pub epoch_ns: Arc<AtomicU64>,
    /// MCAP: the `tdc` metadata record (version, commit, preset, digest, overrides,
    /// law, mode, backend, kernel).
    pub metadata: std::collections::BTreeMap<String, String>,
    /// MCAP: the effective preset, attached as `preset.toml`.
    pub preset_toml: Option<String>,
    /// MCAP schema: the unit of positions (`rad`, `m`) and of commands (`N·m`, `V`).
    pub position_unit: String,
    pub command_unit: String,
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

/// The file a recording goes to, created before anything runs.
#[derive(Debug)]
pub struct RecordFile {
    file: File,
    path: PathBuf,
}

impl RecordFile {
    /// Creates (truncates) `path`: a start-up error if it cannot be written.
    pub fn create(path: &Path) -> std::io::Result<Self> {
        Ok(Self {
            file: File::create(path)?,
            path: path.to_owned(),
        })
    }

    /// Whether `other` is the same file (device and inode), however it was named.
    pub fn is_same_file(&self, other: &File) -> bool {
        use std::os::unix::fs::MetadataExt as _;
        match (self.file.metadata(), other.metadata()) {
            (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
            _ => false,
        }
    }
}

impl Recorder {
    /// Creates the file (errors here are start-up errors) and starts the writer thread.
    pub fn start(
        path: &Path,
        layout: Layout,
        capacity: usize,
        overflow: Overflow,
    ) -> std::io::Result<(RecordSink, Self)> {
        Self::start_on(RecordFile::create(path)?, layout, capacity, overflow)
    }

    /// Starts the writer thread on a file already created.
    pub fn start_on(
        file: RecordFile,
        layout: Layout,
        capacity: usize,
        overflow: Overflow,
    ) -> std::io::Result<(RecordSink, Self)> {
        let RecordFile { file, path } = file;
        let path = path.as_path();
        let format = Format::of(path);
        let (producer, consumer) = rtrb::RingBuffer::new(capacity);
        let written = Arc::new(AtomicU64::new(0));
        let counter = Arc::clone(&written);
        let failed = Arc::new(AtomicBool::new(false));
        let failed_flag = Arc::clone(&failed);
        let handle = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                let result = write_rows(
                    consumer,
                    BufWriter::with_capacity(1 << 20, file),
                    format,
                    &layout,
                    &counter,
                );
                if result.is_err() {
                    failed_flag.store(true, Ordering::Relaxed);
                }
                result
            })?;
        Ok((
            RecordSink {
                producer,
                overflow,
                lost: 0,
                lost_transitions: 0,
                pushed: 0,
                failed,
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

/// File format of a recording, from the file name: `.mcap` is MCAP (opens directly in
/// Foxglove and PlotJuggler: one JSON message per cycle on topic `/tdc/cycle`), anything
/// else CSV.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Csv,
    Mcap,
}

impl Format {
    pub fn of(path: &Path) -> Self {
        match path.extension().and_then(|e| e.to_str()) {
            Some(e) if e.eq_ignore_ascii_case("mcap") => Self::Mcap,
            _ => Self::Csv,
        }
    }
}

/// One output format, on the writer thread.
trait RowWriter {
    fn row(&mut self, r: &CycleRecord) -> std::io::Result<()>;
    fn transition(&mut self, t: &Transition) -> std::io::Result<()>;
    fn note(&mut self, n: &Note) -> std::io::Result<()>;
    /// Hands what is buffered to the kernel.
    fn flush(&mut self) -> std::io::Result<()>;
    fn finish(self: Box<Self>) -> std::io::Result<()>;
}

struct Csv {
    out: BufWriter<File>,
    axes: usize,
    timing: bool,
}

impl Csv {
    fn new(mut out: BufWriter<File>, layout: &Layout) -> std::io::Result<Self> {
        write!(out, "seq,cycle,t_s")?;
        // Units in the names, as `t_s` and the `_ns` columns have them (`joint1_err_rad`,
        // `x_cmd_V`); without units given (a library user's layout), the bare names.
        let (p, c) = (
            csv_unit(&layout.position_unit),
            csv_unit(&layout.command_unit),
        );
        let acc = if p.is_empty() {
            String::new()
        } else {
            format!("{p}_s2")
        };
        for name in &layout.axis_names {
            write!(
                out,
                ",{name}_ref{p},{name}_pos{p},{name}_err{p},{name}_cmd{c},{name}_eps_hat{acc}"
            )?;
        }
        if layout.timing {
            write!(out, ",wake_latency_ns,compute_ns,exchange_ns,period_ns")?;
        }
        writeln!(out, ",state")?;
        Ok(Self {
            out,
            axes: layout.axis_names.len(),
            timing: layout.timing,
        })
    }
}

/// A unit as a column-name suffix: `_rad`, `_m`, `_Nm`, `_V`; empty for none.
fn csv_unit(unit: &str) -> String {
    let ascii: String = unit.chars().filter(char::is_ascii_alphanumeric).collect();
    if ascii.is_empty() {
        ascii
    } else {
        format!("_{ascii}")
    }
}

impl RowWriter for Csv {
    fn row(&mut self, r: &CycleRecord) -> std::io::Result<()> {
        let out = &mut self.out;
        write!(out, "{},{},{}", r.seq, r.cycle, r.t_s)?;
        for i in 0..self.axes {
            write!(
                out,
                ",{},{},{},{},{}",
                r.reference[i], r.position[i], r.error[i], r.command[i], r.eps_hat[i]
            )?;
        }
        if self.timing {
            let t = r.timing;
            write!(
                out,
                ",{},{},{},{}",
                t.wake_latency_ns, t.compute_ns, t.exchange_ns, t.period_ns
            )?;
        }
        writeln!(out, ",{}", r.state.name())
    }

    /// A comment line where it happened: `# transition cycle=… t_s=… enabled -> faulted: …`
    /// (`pandas.read_csv(path, comment="#")` skips it).
    fn transition(&mut self, t: &Transition) -> std::io::Result<()> {
        writeln!(
            self.out,
            "# transition cycle={} t_s={} {} -> {}: {}",
            t.cycle,
            t.t_s,
            t.from.name(),
            t.to.name(),
            t.cause
        )
    }

    /// `# set cycle=… t_s=… key=value (was old)`
    fn note(&mut self, n: &Note) -> std::io::Result<()> {
        writeln!(
            self.out,
            "# set cycle={} t_s={} {}",
            n.cycle,
            n.t_s,
            n.text()
        )
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }

    fn finish(self: Box<Self>) -> std::io::Result<()> {
        let mut out = self.out;
        out.flush()?;
        sync(out.into_inner().map_err(|e| e.into_error())?)
    }
}

struct Mcap {
    writer: mcap::Writer<BufWriter<File>>,
    channel: u16,
    events: u16,
    /// Sequence numbers of the events channel.
    event_seq: u32,
    /// Parameters set online.
    params: u16,
    param_seq: u32,
    /// Added to every log time: the wall clock at t = 0, read once the first record comes
    /// (the loop sets it before its first cycle).
    epoch: Arc<AtomicU64>,
    epoch_ns: Option<u64>,
    /// The wall clock when the file was made: the epoch when the loop set none.
    created_ns: u64,
    /// Time of the last cycle written, ns (an event after it is logged then).
    last_ns: u64,
    axis_names: Vec<String>,
    timing: bool,
    buf: Vec<u8>,
}

fn mcap_err(e: mcap::McapError) -> std::io::Error {
    std::io::Error::other(e.to_string())
}

impl Mcap {
    const TOPIC: &'static str = "/tdc/cycle";
    const EVENTS: &'static str = "/tdc/supervisor";
    const PARAMS: &'static str = "/tdc/parameters";

    fn new(out: BufWriter<File>, layout: &Layout) -> std::io::Result<Self> {
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(MCAP_CHUNK_BYTES))
            .profile("")
            .create(out)
            .map_err(mcap_err)?;
        // Every field with its unit: rad for rotary axes, m for linear ones, the command
        // in the drive's unit (N·m or V).
        let (pos_unit, cmd_unit) = (&layout.position_unit, &layout.command_unit);
        let number = |d: String| serde_json::json!({"type": "number", "description": d});
        let mut joint_props = serde_json::Map::new();
        for (key, what) in [
            ("ref", format!("the reference θd(k), {pos_unit}")),
            (
                "ref_vel",
                format!("the reference's velocity θ̇d(k), {pos_unit}/s"),
            ),
            (
                "ref_acc",
                format!("the reference's acceleration θ̈d(k), {pos_unit}/s²"),
            ),
            ("pos", format!("the measured position θ(k), {pos_unit}")),
            ("err", format!("the tracking error θd − θ, {pos_unit}")),
            ("cmd", format!("the command u(k) sent, {cmd_unit}")),
            (
                "eps_hat",
                format!("TDCGE's gradient estimate ε̂ (0 otherwise), {pos_unit}/s²"),
            ),
        ] {
            joint_props.insert(key.into(), number(what));
        }
        let joint = serde_json::json!({
            "type": "object", "properties": joint_props,
            "required": ["ref", "ref_vel", "ref_acc", "pos", "err", "cmd", "eps_hat"]
        });
        let mut joints = serde_json::Map::new();
        for name in &layout.axis_names {
            joints.insert(name.clone(), joint.clone());
        }
        let schema = serde_json::json!({
            "type": "object",
            "title": "tdc.Cycle",
            "properties": {
                "seq": {"type": "integer", "description": "1, 2, 3… per record: a gap is a lost record"},
                "cycle": {"type": "integer", "description": "the period index k (t = k·L)"},
                "t_s": {"type": "number", "description": "the run's time k·L, s"},
                "joints": {"type": "object", "properties": joints},
                "counts": {
                    "type": "array", "items": {"type": "integer"},
                    "description": "the drive's raw encoder counts per axis in the cycle's answer (θ(k+1)), counts"
                },
                "faults": {"type": "integer", "description": "the drive's fault bits in the answer (hal::Faults)"},
                "status": {"type": "integer", "description": "the drive's status bits in the answer (hal::Status)"},
                "timing_ns": {
                    "type": "object",
                    "description": "real time only, ns: wake-up latency, compute, exchange, period",
                    "properties": {
                        "wake_latency": {"type": "integer"}, "compute": {"type": "integer"},
                        "exchange": {"type": "integer"}, "period": {"type": "integer"}
                    }
                },
                "state": {
                    "type": "string",
                    "enum": ["disabled", "enabling", "enabled", "stopping", "faulted"],
                    "description": "the supervisor's state after the cycle"
                }
            },
            "required": ["seq", "cycle", "t_s", "joints", "counts", "faults", "status", "state"]
        });
        let schema_id = writer
            .add_schema("tdc.Cycle", "jsonschema", schema.to_string().as_bytes())
            .map_err(mcap_err)?;
        let channel = writer
            .add_channel(
                schema_id,
                Self::TOPIC,
                "json",
                &std::collections::BTreeMap::new(),
            )
            .map_err(mcap_err)?;
        let event_schema = serde_json::json!({
            "type": "object",
            "title": "tdc.Transition",
            "properties": {
                "cycle": {"type": "integer"},
                "t_s": {"type": "number"},
                "from": {"type": "string"},
                "to": {"type": "string"},
                "cause": {"type": "string"},
                "trip": {"type": "object", "description": "limit, axis, value, bound (SI), cycle"}
            }
        });
        let event_schema_id = writer
            .add_schema(
                "tdc.Transition",
                "jsonschema",
                event_schema.to_string().as_bytes(),
            )
            .map_err(mcap_err)?;
        let events = writer
            .add_channel(
                event_schema_id,
                Self::EVENTS,
                "json",
                &std::collections::BTreeMap::new(),
            )
            .map_err(mcap_err)?;
        let param_schema = serde_json::json!({
            "type": "object",
            "title": "tdc.Parameter",
            "properties": {
                "cycle": {"type": "integer", "description": "the first period it held"},
                "t_s": {"type": "number"},
                "set": {"type": "string", "description": "key=value (was old), as --set"}
            }
        });
        let param_schema_id = writer
            .add_schema(
                "tdc.Parameter",
                "jsonschema",
                param_schema.to_string().as_bytes(),
            )
            .map_err(mcap_err)?;
        let params = writer
            .add_channel(
                param_schema_id,
                Self::PARAMS,
                "json",
                &std::collections::BTreeMap::new(),
            )
            .map_err(mcap_err)?;
        // What the run was, before its first message: a reader of a file cut short (a
        // killed run) finds them too.
        let created_ns = realtime_ns();
        if !layout.metadata.is_empty() {
            writer
                .write_metadata(&mcap::records::Metadata {
                    name: "tdc".into(),
                    metadata: layout.metadata.clone(),
                })
                .map_err(mcap_err)?;
        }
        if let Some(toml) = &layout.preset_toml {
            writer
                .attach(&mcap::Attachment {
                    log_time: created_ns,
                    create_time: created_ns,
                    name: "preset.toml".into(),
                    media_type: "application/toml".into(),
                    data: std::borrow::Cow::Owned(toml.clone().into_bytes()),
                })
                .map_err(mcap_err)?;
        }
        Ok(Self {
            writer,
            channel,
            events,
            params,
            epoch: Arc::clone(&layout.epoch_ns),
            epoch_ns: None,
            created_ns,
            param_seq: 0,
            event_seq: 0,
            last_ns: 0,
            axis_names: layout.axis_names.clone(),
            timing: layout.timing,
            buf: Vec::with_capacity(1024),
        })
    }
}

impl Mcap {
    fn epoch(&mut self) -> u64 {
        let (epoch, created) = (&self.epoch, self.created_ns);
        *self
            .epoch_ns
            .get_or_insert_with(|| match epoch.load(Ordering::Acquire) {
                0 => created,
                e => e,
            })
    }
}

/// CLOCK_REALTIME, ns since the epoch (0 if the clock is before it).
pub fn realtime_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

impl RowWriter for Mcap {
    fn row(&mut self, r: &CycleRecord) -> std::io::Result<()> {
        let mut joints = serde_json::Map::new();
        for (i, name) in self.axis_names.iter().enumerate() {
            joints.insert(
                name.clone(),
                serde_json::json!({
                    "ref": r.reference[i], "ref_vel": r.reference_vel[i],
                    "ref_acc": r.reference_acc[i], "pos": r.position[i], "err": r.error[i],
                    "cmd": r.command[i], "eps_hat": r.eps_hat[i]
                }),
            );
        }
        let mut msg = serde_json::json!({
            "seq": r.seq, "cycle": r.cycle, "t_s": r.t_s, "joints": joints,
            "counts": &r.counts[..self.axis_names.len()], "faults": r.faults,
            "status": r.status, "state": r.state.name()
        });
        if self.timing {
            let t = r.timing;
            msg["timing_ns"] = serde_json::json!({
                "wake_latency": t.wake_latency_ns, "compute": t.compute_ns,
                "exchange": t.exchange_ns, "period": t.period_ns
            });
        }
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, &msg).map_err(std::io::Error::other)?;
        let time_ns = self.epoch() + (r.t_s * 1e9).round() as u64;
        self.last_ns = time_ns;
        let header = mcap::records::MessageHeader {
            channel_id: self.channel,
            sequence: r.seq as u32,
            log_time: time_ns,
            publish_time: time_ns,
        };
        self.writer
            .write_to_known_channel(&header, &self.buf)
            .map_err(mcap_err)
    }

    fn transition(&mut self, t: &Transition) -> std::io::Result<()> {
        let mut msg = serde_json::json!({
            "cycle": t.cycle, "t_s": t.t_s, "from": t.from.name(), "to": t.to.name(),
            "cause": t.cause.to_string()
        });
        if let crate::supervisor::Cause::Trip(trip, reaction) = t.cause {
            msg["trip"] = serde_json::json!({
                "limit": trip.limit.name(), "axis": trip.axis, "value": trip.value,
                "bound": trip.bound, "cycle": trip.cycle,
                "reaction": reaction.name()
            });
        }
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, &msg).map_err(std::io::Error::other)?;
        let time_ns = (self.epoch() + (t.t_s * 1e9).round() as u64).max(self.last_ns);
        self.event_seq += 1;
        let header = mcap::records::MessageHeader {
            channel_id: self.events,
            sequence: self.event_seq,
            log_time: time_ns,
            publish_time: time_ns,
        };
        self.writer
            .write_to_known_channel(&header, &self.buf)
            .map_err(mcap_err)
    }

    fn note(&mut self, n: &Note) -> std::io::Result<()> {
        let msg = serde_json::json!({"cycle": n.cycle, "t_s": n.t_s, "set": n.text()});
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, &msg).map_err(std::io::Error::other)?;
        let time_ns = (self.epoch() + (n.t_s * 1e9).round() as u64).max(self.last_ns);
        self.param_seq += 1;
        let header = mcap::records::MessageHeader {
            channel_id: self.params,
            sequence: self.param_seq,
            log_time: time_ns,
            publish_time: time_ns,
        };
        self.writer
            .write_to_known_channel(&header, &self.buf)
            .map_err(mcap_err)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        // Closes the open chunk and writes it: a reader can stream up to here.
        self.writer.flush().map_err(mcap_err)
    }

    fn finish(self: Box<Self>) -> std::io::Result<()> {
        let mut writer = self.writer;
        writer.finish().map_err(mcap_err)?;
        let mut out = writer.into_inner();
        out.flush()?;
        sync(out.into_inner().map_err(|e| e.into_error())?)
    }
}

/// The whole rows a CSV recording has on its disk (a row cut where the disk filled is
/// not one); `None` for MCAP. For the summary of a recording that failed: the rows
/// handed to the writer are more than the disk took.
pub fn whole_rows_on_disk(path: &Path) -> Option<u64> {
    use std::io::BufRead as _;
    if Format::of(path) != Format::Csv {
        return None;
    }
    // A regular file only (not /dev/full, which reads as endless zeros).
    let (file, _) = config::input::open_regular(path, u64::MAX).ok()?;
    let mut reader = std::io::BufReader::new(file);
    let (mut rows, mut line, mut first) = (0u64, Vec::new(), true);
    loop {
        line.clear();
        match reader.read_until(b'\n', &mut line) {
            Ok(0) => return Some(rows),
            Ok(_) if line.ends_with(b"\n") => {
                if !first && !line.starts_with(b"#") {
                    rows += 1;
                }
                first = false;
            }
            Ok(_) => return Some(rows),
            Err(_) => return None,
        }
    }
}

/// Syncs a finished recording to its disk; a file that cannot be synced because it is
/// no disk's (`/dev/null`, a character device: EINVAL) has nothing to sync.
fn sync(file: File) -> std::io::Result<()> {
    match file.sync_all() {
        Err(e) if e.raw_os_error() == Some(libc::EINVAL) => Ok(()),
        r => r,
    }
}

fn write_rows(
    mut consumer: rtrb::Consumer<Entry>,
    out: BufWriter<File>,
    format: Format,
    layout: &Layout,
    written: &AtomicU64,
) -> std::io::Result<WriterReport> {
    let mut writer: Box<dyn RowWriter> = match format {
        Format::Csv => Box::new(Csv::new(out, layout)?),
        Format::Mcap => Box::new(Mcap::new(out, layout)?),
    };
    let mut rows = 0u64;
    writer.flush()?;
    let mut flushed = Instant::now();
    loop {
        match consumer.pop() {
            Ok(Entry::Transition(t)) => writer.transition(&t)?,
            Ok(Entry::Note(n)) => writer.note(&n)?,
            Ok(Entry::Cycle(r)) => {
                writer.row(&r)?;
                rows += 1;
                written.store(rows, Ordering::Relaxed);
                if rows.is_multiple_of(64) && flushed.elapsed() >= FLUSH_EVERY {
                    writer.flush()?;
                    flushed = Instant::now();
                }
            }
            // The producer is gone and everything it pushed has been written.
            Err(_) if consumer.is_abandoned() && consumer.is_empty() => break,
            Err(_) => {
                if flushed.elapsed() >= FLUSH_EVERY {
                    writer.flush()?;
                    flushed = Instant::now();
                }
                std::thread::sleep(Duration::from_micros(500));
            }
        }
    }
    writer.finish()?;
    Ok(WriterReport { rows })
}
