//! Live figures of a long run, as `halcmd show thread` gives them: the loop stores a few
//! numbers in atomics every cycle ([`Progress`], an [`Observer`]); a reporter thread, not
//! real-time, logs them every few seconds: where the run is, its rate against real time,
//! overruns, the worst wake-up latency of the interval and the largest tracking error.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::cycle::CycleRecord;
use crate::runtime::Observer;

/// What the loop publishes for the reporter (lock-free stores only).
#[derive(Debug, Default)]
pub struct Progress {
    cycles: AtomicU64,
    t_bits: AtomicU64,
    overruns: AtomicU64,
    /// The largest |e| over every joint since the start (f64 bits, SI).
    max_err_bits: AtomicU64,
    /// The worst wake-up latency since the reporter last read it, ns.
    wake_max_ns: AtomicI64,
}

impl Progress {
    fn max_err(&self) -> f64 {
        f64::from_bits(self.max_err_bits.load(Ordering::Relaxed))
    }
}

/// The loop's side: [`Progress`], and another observer (the state stream) called first.
pub struct Tee<'a> {
    pub first: Option<&'a mut dyn Observer>,
    pub progress: &'a Progress,
    pub axes: usize,
}

impl core::fmt::Debug for Tee<'_> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Tee")
            .field("axes", &self.axes)
            .finish_non_exhaustive()
    }
}

impl Observer for Tee<'_> {
    fn cycle(&mut self, r: &CycleRecord, overruns: u64) {
        if let Some(o) = self.first.as_deref_mut() {
            o.cycle(r, overruns);
        }
        let p = self.progress;
        p.cycles.fetch_add(1, Ordering::Relaxed);
        p.t_bits.store(r.t_s.to_bits(), Ordering::Relaxed);
        p.overruns.store(overruns, Ordering::Relaxed);
        let e = r.error[..self.axes]
            .iter()
            .fold(0.0_f64, |m, e| m.max(e.abs()));
        if e > p.max_err() {
            p.max_err_bits.store(e.to_bits(), Ordering::Relaxed);
        }
        p.wake_max_ns
            .fetch_max(r.timing.wake_latency_ns, Ordering::Relaxed);
    }
}

/// The reporter thread; stopped when dropped.
#[derive(Debug)]
pub struct Reporter {
    quit: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
}

impl Drop for Reporter {
    fn drop(&mut self) {
        self.quit.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            h.thread().unpark();
            let _ = h.join();
        }
    }
}

impl Reporter {
    /// Logs `progress` every `every` (an info line): `duration_s` is the run's length in
    /// its own time (`None`: serving, no end), `unit` and `scale` how errors read (° or
    /// mm).
    pub fn start(
        progress: Arc<Progress>,
        every: Duration,
        duration_s: Option<f64>,
        unit: &'static str,
        scale: f64,
    ) -> std::io::Result<Self> {
        let quit = Arc::new(AtomicBool::new(false));
        let q = Arc::clone(&quit);
        let handle = std::thread::Builder::new()
            .name("progress".into())
            .spawn(move || {
                let began = Instant::now();
                let (mut last_cycles, mut last_at) = (0u64, began);
                loop {
                    std::thread::park_timeout(every);
                    if q.load(Ordering::Relaxed) {
                        return;
                    }
                    if last_at.elapsed() < every {
                        continue;
                    }
                    let now = Instant::now();
                    let cycles = progress.cycles.load(Ordering::Relaxed);
                    let t = f64::from_bits(progress.t_bits.load(Ordering::Relaxed));
                    let rate = (cycles - last_cycles) as f64 / (now - last_at).as_secs_f64();
                    let wall = began.elapsed().as_secs_f64();
                    let wake_us = progress.wake_max_ns.swap(0, Ordering::Relaxed) as f64 / 1e3;
                    let err = progress.max_err() * scale;
                    let overruns = progress.overruns.load(Ordering::Relaxed);
                    (last_cycles, last_at) = (cycles, now);
                    match duration_s {
                        Some(d) if d > 0.0 => {
                            let speed = if wall > 0.0 { t / wall } else { 0.0 };
                            let eta = if speed > 0.0 {
                                (d - t).max(0.0) / speed
                            } else {
                                0.0
                            };
                            tracing::info!(
                                "progress: t = {t:.1} s of {d:.1} ({:.0} %), {cycles} cycles, \
                                 {rate:.0} cycles/s ({speed:.1}x real time), ETA {eta:.0} s, \
                                 overruns {overruns}, wake-up max {wake_us:.0} us, \
                                 max |e| {err:.6} {unit}",
                                100.0 * t / d
                            );
                        }
                        _ => tracing::info!(
                            "progress: t = {t:.1} s, {cycles} cycles, {rate:.0} cycles/s, \
                             overruns {overruns}, wake-up max {wake_us:.0} us, max |e| \
                             {err:.6} {unit}"
                        ),
                    }
                }
            })?;
        Ok(Self {
            quit,
            handle: Some(handle),
        })
    }
}
