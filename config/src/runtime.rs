//! The `[runtime]` table: how the controller runs (backend, pacing, real-time thread).
//! Optional in a preset; every key has a default suited to an offline lockstep run.

use serde::{Deserialize, Serialize};

use crate::{ConfigError, fixed_name};

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawRuntime {
    /// "in-process" or "iceoryx2".
    #[serde(default = "default_backend")]
    pub backend: String,
    /// "lockstep" or "realtime".
    #[serde(default = "default_mode")]
    pub mode: String,
    /// Prefix of the shared-memory service names (iceoryx2 backend).
    #[serde(default = "default_prefix")]
    pub service_prefix: String,
    /// How long to wait for a drive's answer before the cycle fails, ms (lockstep).
    #[serde(default = "default_timeout")]
    pub exchange_timeout_ms: f64,
    /// Real time: how long the controller waits for each feedback, ms. A drive that is
    /// gone, stopped or silent is detected within this, not after exchange_timeout_ms.
    #[serde(default = "default_feedback_deadline")]
    pub feedback_deadline_ms: f64,
    /// Drive watchdog in realtime mode, ms: with no fresh command for this long the
    /// drive (simulated in-process, or plant-sim) goes to its safe output and reports
    /// the watchdog fault. 0 turns it off. Lockstep has none (time passes only with
    /// commands).
    #[serde(default = "default_watchdog")]
    pub watchdog_ms: f64,
    /// SCHED_FIFO priority of the loop thread in realtime mode, 1..=99 (0: none).
    #[serde(default = "default_priority")]
    pub priority: i32,
    /// CPU to pin the loop thread to (realtime mode).
    pub cpu: Option<usize>,
    /// mlockall in realtime mode.
    #[serde(default = "yes")]
    pub lock_memory: bool,
    /// Timer slack of the loop thread, ns.
    #[serde(default = "default_slack")]
    pub timer_slack_ns: u64,
    /// Stack to pre-fault before the loop, KiB.
    #[serde(default = "default_stack")]
    pub prefault_stack_kib: usize,
    /// Hold /dev/cpu_dma_latency at this value, µs, while running in realtime mode
    /// (-1: leave it alone).
    #[serde(default)]
    pub cpu_dma_latency_us: i32,
    /// Run even if a real-time setting fails (logged loudly).
    #[serde(default)]
    pub allow_degraded: bool,
    /// "skip" or "stop".
    #[serde(default = "default_overrun")]
    pub overrun: String,
    /// Records the queue to the recorder thread holds.
    #[serde(default = "default_queue")]
    pub record_queue: usize,
}

impl Default for RawRuntime {
    fn default() -> Self {
        toml::from_str("").unwrap_or_else(|_| unreachable!("every key has a default"))
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BackendKind {
    InProcess,
    Iceoryx2,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Lockstep,
    Realtime,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Overrun {
    Skip,
    Stop,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RuntimeParams {
    pub backend: BackendKind,
    pub mode: Mode,
    pub service_prefix: [u8; 64],
    pub exchange_timeout_s: f64,
    /// Real-time wait for each feedback, s.
    pub feedback_deadline_s: f64,
    /// Realtime drive watchdog, s (None: off).
    pub watchdog_s: Option<f64>,
    pub priority: i32,
    pub cpu: Option<usize>,
    pub lock_memory: bool,
    pub timer_slack_ns: u64,
    pub prefault_stack_bytes: usize,
    pub cpu_dma_latency_us: Option<i32>,
    pub allow_degraded: bool,
    pub overrun: Overrun,
    pub record_queue: usize,
}

impl RuntimeParams {
    /// The real-time thread settings this table asks for.
    pub fn rt_settings(&self) -> hal::rt::RtSettings {
        hal::rt::RtSettings {
            priority: self.priority,
            cpu: self.cpu,
            lock_memory: self.lock_memory,
            timer_slack_ns: Some(self.timer_slack_ns),
            prefault_stack_bytes: self.prefault_stack_bytes,
            cpu_dma_latency_us: self.cpu_dma_latency_us,
            allow_degraded: self.allow_degraded,
        }
    }

    pub fn service_prefix(&self) -> &str {
        let end = self
            .service_prefix
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(64);
        core::str::from_utf8(&self.service_prefix[..end]).unwrap_or("")
    }
}

pub(crate) fn validate(r: &RawRuntime, file: &str) -> Result<RuntimeParams, ConfigError> {
    let fail = |key: &str, value: String, allowed: &str| ConfigError::Invalid {
        file: file.to_owned(),
        key: format!("runtime.{key}"),
        value,
        allowed: allowed.to_owned(),
    };
    let backend = match r.backend.as_str() {
        "in-process" => BackendKind::InProcess,
        "iceoryx2" => BackendKind::Iceoryx2,
        o => {
            return Err(fail(
                "backend",
                format!("{o:?}"),
                "one of \"in-process\", \"iceoryx2\"",
            ));
        }
    };
    let mode = match r.mode.as_str() {
        "lockstep" => Mode::Lockstep,
        "realtime" => Mode::Realtime,
        o => {
            return Err(fail(
                "mode",
                format!("{o:?}"),
                "one of \"lockstep\", \"realtime\"",
            ));
        }
    };
    let p = &r.service_prefix;
    if p.is_empty()
        || p.len() > 48
        || !p
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
    {
        return Err(fail(
            "service_prefix",
            format!("{p:?}"),
            "1 to 48 characters of [A-Za-z0-9_-]",
        ));
    }
    if !(r.exchange_timeout_ms.is_finite()
        && r.exchange_timeout_ms > 0.0
        && r.exchange_timeout_ms <= 60_000.0)
    {
        return Err(fail(
            "exchange_timeout_ms",
            r.exchange_timeout_ms.to_string(),
            "must be in (0, 60000]",
        ));
    }
    if !(r.feedback_deadline_ms.is_finite()
        && r.feedback_deadline_ms > 0.0
        && r.feedback_deadline_ms <= 1000.0)
    {
        return Err(fail(
            "feedback_deadline_ms",
            r.feedback_deadline_ms.to_string(),
            "must be in (0, 1000] ms",
        ));
    }
    if !(r.watchdog_ms.is_finite() && (0.0..=60_000.0).contains(&r.watchdog_ms)) {
        return Err(fail(
            "watchdog_ms",
            r.watchdog_ms.to_string(),
            "must be 0 (off) to 60000 ms",
        ));
    }
    if !(0..=99).contains(&r.priority) {
        return Err(fail(
            "priority",
            r.priority.to_string(),
            "must be 0 (no SCHED_FIFO) to 99",
        ));
    }
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    if let Some(cpu) = r.cpu
        && cpu >= 1024
    {
        return Err(fail(
            "cpu",
            cpu.to_string(),
            &format!("must be a CPU number (this machine has {cpus})"),
        ));
    }
    if r.timer_slack_ns == 0 || r.timer_slack_ns > 1_000_000_000 {
        return Err(fail(
            "timer_slack_ns",
            r.timer_slack_ns.to_string(),
            "must be 1 to 1e9 ns",
        ));
    }
    if r.prefault_stack_kib > 8 * 1024 {
        return Err(fail(
            "prefault_stack_kib",
            r.prefault_stack_kib.to_string(),
            "must be 0 to 8192 KiB",
        ));
    }
    if !(-1..=1_000_000).contains(&r.cpu_dma_latency_us) {
        return Err(fail(
            "cpu_dma_latency_us",
            r.cpu_dma_latency_us.to_string(),
            "must be -1 (leave alone) or 0 to 1000000 µs",
        ));
    }
    let overrun = match r.overrun.as_str() {
        "skip" => Overrun::Skip,
        "stop" => Overrun::Stop,
        o => {
            return Err(fail(
                "overrun",
                format!("{o:?}"),
                "one of \"skip\", \"stop\"",
            ));
        }
    };
    if !(16..=1 << 24).contains(&r.record_queue) {
        return Err(fail(
            "record_queue",
            r.record_queue.to_string(),
            "must be 16 to 16777216 records",
        ));
    }
    Ok(RuntimeParams {
        backend,
        mode,
        service_prefix: fixed_name(p),
        exchange_timeout_s: r.exchange_timeout_ms / 1000.0,
        feedback_deadline_s: r.feedback_deadline_ms / 1000.0,
        watchdog_s: (r.watchdog_ms > 0.0).then_some(r.watchdog_ms / 1000.0),
        priority: r.priority,
        cpu: r.cpu,
        lock_memory: r.lock_memory,
        timer_slack_ns: r.timer_slack_ns,
        prefault_stack_bytes: r.prefault_stack_kib * 1024,
        cpu_dma_latency_us: (r.cpu_dma_latency_us >= 0).then_some(r.cpu_dma_latency_us),
        allow_degraded: r.allow_degraded,
        overrun,
        record_queue: r.record_queue,
    })
}

fn default_backend() -> String {
    "in-process".into()
}
fn default_mode() -> String {
    "lockstep".into()
}
fn default_prefix() -> String {
    "tdc".into()
}
fn default_timeout() -> f64 {
    1000.0
}
fn default_feedback_deadline() -> f64 {
    5.0
}
fn default_watchdog() -> f64 {
    50.0
}
fn default_priority() -> i32 {
    80
}
fn yes() -> bool {
    true
}
fn default_slack() -> u64 {
    1
}
fn default_stack() -> usize {
    512
}
fn default_overrun() -> String {
    "skip".into()
}
fn default_queue() -> usize {
    1 << 16
}
