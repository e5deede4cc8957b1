//! Real-time thread set-up and the preflight that checks it took effect.
//!
//! [`apply`] runs on the thread that will run the loop, before the loop: memory lock,
//! CPU affinity, SCHED_FIFO priority, timer slack, a pre-faulted stack. Each setting is
//! read back after it is made. A setting that did not take effect is an error unless
//! the configuration allows a degraded mode; then it is returned as a warning for the
//! caller to log loudly. [`system`] reports what the kernel offers (preemption model,
//! RT throttling, isolated CPUs), which no setting can change.

use serde::Serialize;

/// What the configuration asks of the real-time thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RtSettings {
    /// SCHED_FIFO priority 1..=99; 0 leaves the thread SCHED_OTHER.
    pub priority: i32,
    /// Pin the thread to this CPU.
    pub cpu: Option<usize>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`.
    pub lock_memory: bool,
    /// `PR_SET_TIMERSLACK`, ns (1 is the smallest the kernel takes).
    pub timer_slack_ns: Option<u64>,
    /// Bytes of stack to touch before the loop, so that it never page-faults.
    pub prefault_stack_bytes: usize,
    /// Hold `/dev/cpu_dma_latency` at this many µs for the run (0: keep CPUs out of deep
    /// idle states, whose exit latency is otherwise added to every wake-up).
    pub cpu_dma_latency_us: Option<i32>,
    /// Continue (with loud warnings) when a setting fails.
    pub allow_degraded: bool,
}

impl RtSettings {
    /// No real-time settings at all (lockstep and tests).
    pub const NONE: Self = Self {
        priority: 0,
        cpu: None,
        lock_memory: false,
        timer_slack_ns: None,
        prefault_stack_bytes: 0,
        cpu_dma_latency_us: None,
        allow_degraded: true,
    };
}

/// One checked setting.
#[derive(Debug, Clone, Serialize, PartialEq, Eq)]
pub struct Check {
    pub setting: &'static str,
    pub wanted: String,
    pub got: String,
    pub ok: bool,
}

/// What the kernel offers.
#[derive(Debug, Clone, Serialize, PartialEq, Eq)]
pub struct SystemInfo {
    /// From `uname -v` and `/sys/kernel/realtime`: "PREEMPT_RT", "PREEMPT", "voluntary"…
    pub preemption: String,
    pub kernel: String,
    /// `/proc/sys/kernel/sched_rt_runtime_us` (-1: RT throttling off).
    pub rt_runtime_us: Option<i64>,
    pub rt_period_us: Option<i64>,
    /// `/sys/devices/system/cpu/isolated`.
    pub isolated_cpus: String,
    pub online_cpus: usize,
}

#[derive(Debug, Clone, Serialize, PartialEq, Eq)]
pub struct Preflight {
    pub checks: Vec<Check>,
    pub system: SystemInfo,
}

/// Settings that last only while a file stays open (the PM QoS request of
/// `/dev/cpu_dma_latency`). Keep it alive for the run.
#[derive(Debug, Default)]
pub struct RtGuard {
    _dma_latency: Option<std::fs::File>,
}

impl Preflight {
    pub fn failures(&self) -> impl Iterator<Item = &Check> {
        self.checks.iter().filter(|c| !c.ok)
    }
}

#[derive(Debug, thiserror::Error)]
#[error(
    "real-time setting {setting} failed: wanted {wanted}, got {got} (set runtime.allow_degraded = true to run anyway)"
)]
pub struct RtError {
    pub setting: &'static str,
    pub wanted: String,
    pub got: String,
}

fn errno() -> String {
    std::io::Error::last_os_error().to_string()
}

/// Applies the settings to the calling thread and checks each one.
pub fn apply(s: &RtSettings) -> Result<(Preflight, RtGuard), RtError> {
    let mut checks = Vec::new();
    let mut guard = RtGuard::default();

    if let Some(us) = s.cpu_dma_latency_us {
        use std::io::{Read, Write};
        let opened = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open("/dev/cpu_dma_latency");
        let (ok, got) = match opened {
            Ok(mut f) => match f.write_all(&us.to_ne_bytes()) {
                Ok(()) => {
                    let mut now = [0u8; 4];
                    let read = std::fs::File::open("/dev/cpu_dma_latency")
                        .and_then(|mut r| r.read_exact(&mut now));
                    let now = i32::from_ne_bytes(now);
                    guard._dma_latency = Some(f);
                    (read.is_ok() && now <= us, format!("{now} µs"))
                }
                Err(e) => (false, e.to_string()),
            },
            Err(e) => (false, e.to_string()),
        };
        checks.push(Check {
            setting: "cpu_dma_latency",
            wanted: format!("{us} µs"),
            got,
            ok,
        });
    }

    if s.lock_memory {
        // SAFETY: mlockall takes flags only.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        let locked = read_status_kib("VmLck:").unwrap_or(0);
        checks.push(Check {
            setting: "mlockall",
            wanted: "MCL_CURRENT|MCL_FUTURE".into(),
            got: if rc == 0 {
                format!("locked, VmLck {locked} kB")
            } else {
                errno()
            },
            ok: rc == 0 && locked > 0,
        });
    }

    if let Some(cpu) = s.cpu {
        // SAFETY: cpu_set_t is plain data; CPU_SET indexes within it (cpu checked below).
        let (rc, got) = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            if cpu < libc::CPU_SETSIZE as usize {
                libc::CPU_SET(cpu, &mut set);
            }
            let rc = libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
            let err = if rc == 0 { String::new() } else { errno() };
            let mut now: libc::cpu_set_t = std::mem::zeroed();
            libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut now);
            let cpus: Vec<usize> = (0..libc::CPU_SETSIZE as usize)
                .filter(|&c| libc::CPU_ISSET(c, &now))
                .collect();
            (
                rc,
                if rc == 0 {
                    format!("{cpus:?}")
                } else {
                    format!("{err}; now {cpus:?}")
                },
            )
        };
        checks.push(Check {
            setting: "cpu_affinity",
            wanted: format!("[{cpu}]"),
            ok: rc == 0 && got == format!("[{cpu}]"),
            got,
        });
    }

    if s.priority > 0 {
        let param = libc::sched_param {
            sched_priority: s.priority,
        };
        // SAFETY: plain syscalls on the calling thread with a param we own.
        let (rc, policy, prio) = unsafe {
            let rc = libc::sched_setscheduler(0, libc::SCHED_FIFO, &param);
            let policy = libc::sched_getscheduler(0);
            let mut now = libc::sched_param { sched_priority: 0 };
            libc::sched_getparam(0, &mut now);
            (rc, policy, now.sched_priority)
        };
        let err = if rc == 0 {
            String::new()
        } else {
            format!("{}; ", errno())
        };
        checks.push(Check {
            setting: "sched_fifo",
            wanted: format!("SCHED_FIFO {}", s.priority),
            got: format!("{err}{} {prio}", policy_name(policy)),
            ok: policy == libc::SCHED_FIFO && prio == s.priority,
        });
    }

    if let Some(slack) = s.timer_slack_ns {
        // SAFETY: prctl with integer arguments only.
        let (rc, now) = unsafe {
            let rc = libc::prctl(libc::PR_SET_TIMERSLACK, slack as libc::c_ulong, 0, 0, 0);
            (rc, libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0))
        };
        // Since Linux 6.7 an RT (SCHED_FIFO) task has no timer slack at all and reads 0.
        // SAFETY: plain query of the calling thread's policy.
        let rt_task = unsafe { libc::sched_getscheduler(0) } == libc::SCHED_FIFO;
        let zero_for_rt = rt_task && now == 0;
        checks.push(Check {
            setting: "timer_slack",
            wanted: format!("{slack} ns"),
            got: if zero_for_rt {
                "0 ns (an RT task has no slack)".into()
            } else {
                format!("{now} ns")
            },
            ok: rc == 0 && (now as u64 == slack || zero_for_rt),
        });
    }

    if s.prefault_stack_bytes > 0 {
        prefault_stack(s.prefault_stack_bytes);
        checks.push(Check {
            setting: "prefault_stack",
            wanted: format!("{} KiB", s.prefault_stack_bytes / 1024),
            got: "touched".into(),
            ok: true,
        });
    }

    let preflight = Preflight {
        checks,
        system: system(),
    };
    if !s.allow_degraded
        && let Some(c) = preflight.failures().next()
    {
        return Err(RtError {
            setting: c.setting,
            wanted: c.wanted.clone(),
            got: c.got.clone(),
        });
    }
    Ok((preflight, guard))
}

#[inline(never)]
fn prefault_stack(bytes: usize) {
    // Touch a stack array page by page so the pages are present (and, with mlockall,
    // locked) before the loop. 8 MiB is the default main-thread stack; the loop thread is
    // spawned with room for this.
    const CHUNK: usize = 64 * 1024;
    fn touch(left: usize) {
        let mut buf = [0u8; CHUNK];
        for i in (0..CHUNK).step_by(4096) {
            // SAFETY: volatile write inside our own array.
            unsafe { std::ptr::write_volatile(buf.as_mut_ptr().add(i), 1) };
        }
        std::hint::black_box(&buf);
        if left > CHUNK {
            touch(left - CHUNK);
        }
    }
    touch(bytes);
}

fn policy_name(p: libc::c_int) -> &'static str {
    match p {
        libc::SCHED_OTHER => "SCHED_OTHER",
        libc::SCHED_FIFO => "SCHED_FIFO",
        libc::SCHED_RR => "SCHED_RR",
        libc::SCHED_BATCH => "SCHED_BATCH",
        libc::SCHED_IDLE => "SCHED_IDLE",
        _ => "unknown",
    }
}

fn read_status_kib(field: &str) -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = text.lines().find(|l| l.starts_with(field))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn read_i64(path: &str) -> Option<i64> {
    std::fs::read_to_string(path).ok()?.trim().parse().ok()
}

/// What the kernel offers real-time threads.
pub fn system() -> SystemInfo {
    let version = std::fs::read_to_string("/proc/sys/kernel/version").unwrap_or_default();
    let release = std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default();
    let rt_flag = read_i64("/sys/kernel/realtime") == Some(1);
    let preemption = if rt_flag || version.contains("PREEMPT_RT") {
        "PREEMPT_RT"
    } else if version.contains("PREEMPT_DYNAMIC") {
        "PREEMPT_DYNAMIC (not RT)"
    } else if version.contains("PREEMPT") {
        "PREEMPT (not RT)"
    } else {
        "voluntary/none (not RT)"
    };
    SystemInfo {
        preemption: preemption.into(),
        kernel: format!("{} {}", release.trim(), version.trim()),
        rt_runtime_us: read_i64("/proc/sys/kernel/sched_rt_runtime_us"),
        rt_period_us: read_i64("/proc/sys/kernel/sched_rt_period_us"),
        isolated_cpus: std::fs::read_to_string("/sys/devices/system/cpu/isolated")
            .map(|s| {
                if s.trim().is_empty() {
                    "none".into()
                } else {
                    s.trim().to_owned()
                }
            })
            .unwrap_or_else(|_| "unknown".into()),
        online_cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
    }
}

/// Logs a preflight for people: every check, and what the kernel offers. Call it from
/// a thread other than the loop's.
pub fn log_preflight(preflight: &Preflight) {
    for c in &preflight.checks {
        if c.ok {
            tracing::info!(setting = c.setting, got = %c.got, "preflight ok");
        } else {
            tracing::warn!(setting = c.setting, wanted = %c.wanted, got = %c.got, "PREFLIGHT FAILED: running degraded");
        }
    }
    let s = &preflight.system;
    tracing::info!(
        preemption = %s.preemption,
        rt_runtime_us = ?s.rt_runtime_us,
        isolated_cpus = %s.isolated_cpus,
        cpus = s.online_cpus,
        "kernel"
    );
    if !s.preemption.starts_with("PREEMPT_RT") {
        tracing::warn!("kernel is not PREEMPT_RT: expect occasional missed deadlines");
    }
    if s.rt_runtime_us.is_some_and(|r| r >= 0) {
        tracing::warn!(
            "RT throttling is on (sched_rt_runtime_us = {:?}): a runaway RT thread is cut off, \
             and so may the loop be; set it to -1 on a dedicated controller",
            s.rt_runtime_us
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unpinnable() -> RtSettings {
        // CPU 1000 exists in no machine this runs on: the affinity cannot take effect.
        RtSettings {
            cpu: Some(1000),
            ..RtSettings::NONE
        }
    }

    #[test]
    fn a_setting_that_does_not_take_effect_is_an_error_naming_it() {
        // On a thread of its own, so the test harness's threads keep their affinity.
        let result = std::thread::spawn(|| {
            apply(&RtSettings {
                allow_degraded: false,
                ..unpinnable()
            })
            .map(|_| ())
        })
        .join()
        .expect("thread");
        let err = result.expect_err("an impossible affinity must not pass");
        assert_eq!(err.setting, "cpu_affinity");
        assert_eq!(err.wanted, "[1000]");
        assert!(err.to_string().contains("allow_degraded"), "{err}");
    }

    #[test]
    fn degraded_mode_runs_but_reports_the_failure() {
        let (preflight, _guard) =
            std::thread::spawn(|| apply(&unpinnable()).expect("degraded mode runs"))
                .join()
                .expect("thread");
        let failed: Vec<_> = preflight.failures().map(|c| c.setting).collect();
        assert_eq!(failed, ["cpu_affinity"]);
        assert!(!preflight.system.preemption.is_empty());
    }

    #[test]
    fn settings_that_take_effect_are_read_back_as_ok() {
        let (preflight, _guard) = std::thread::spawn(|| {
            apply(&RtSettings {
                cpu: Some(0),
                timer_slack_ns: Some(50_000),
                prefault_stack_bytes: 256 * 1024,
                allow_degraded: false,
                ..RtSettings::NONE
            })
            .expect("CPU 0 and a timer slack are always possible")
        })
        .join()
        .expect("thread");
        assert!(
            preflight.failures().next().is_none(),
            "{:?}",
            preflight.checks
        );
        let slack = preflight
            .checks
            .iter()
            .find(|c| c.setting == "timer_slack")
            .expect("checked");
        assert_eq!(slack.got, "50000 ns");
    }
}
