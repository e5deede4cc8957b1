//! Fixed-size timing statistics: histograms with 1 µs bins up to 5 ms and log-spaced
//! bins past it (eight an octave, to 20 s), maxima with the cycle of the worst,
//! percentiles read off the histogram. Sized at start-up; `add` never allocates.

use serde::Serialize;

/// Number of 1 µs bins; anything above goes to the tail's log-spaced bins (and the
/// exact maximum is kept separately).
pub const BINS: usize = 5000;
/// Log-spaced bins past [`BINS`] µs: [`TAIL_PER_OCTAVE`] an octave, twelve octaves (5 ms
/// to 20.5 s); a longer sample counts in the last.
pub const TAIL_BINS: usize = 96;
pub const TAIL_PER_OCTAVE: usize = 8;
const TAIL_FROM_NS: f64 = BINS as f64 * 1000.0;

/// The tail bin of a sample of `ns` ≥ 5 ms.
fn tail_bin(ns: u64) -> usize {
    let octaves = (ns as f64 / TAIL_FROM_NS).log2();
    ((octaves * TAIL_PER_OCTAVE as f64).floor().max(0.0) as usize).min(TAIL_BINS - 1)
}

/// The upper edge of tail bin `i`, µs.
fn tail_edge_us(i: usize) -> f64 {
    TAIL_FROM_NS / 1000.0 * 2f64.powf((i + 1) as f64 / TAIL_PER_OCTAVE as f64)
}

/// A histogram of non-negative durations in ns, 1 µs resolution.
#[derive(Debug, Clone)]
pub struct Histogram {
    bins: Box<[u64; BINS]>,
    tail: [u64; TAIL_BINS],
    overflow: u64,
    count: u64,
    sum_ns: f64,
    max_ns: u64,
    max_at: u64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

impl Histogram {
    /// Allocates the bins (at start-up, never in the loop).
    pub fn new() -> Self {
        Self {
            bins: Box::new([0; BINS]),
            tail: [0; TAIL_BINS],
            overflow: 0,
            count: 0,
            sum_ns: 0.0,
            max_ns: 0,
            max_at: 0,
        }
    }

    /// Adds one sample taken at `cycle`. Negative values (early wake-ups) count as 0.
    pub fn add(&mut self, ns: i64, cycle: u64) {
        let ns = ns.max(0) as u64;
        let bin = (ns / 1000) as usize;
        if bin < BINS {
            self.bins[bin] += 1;
        } else {
            self.overflow += 1;
            self.tail[tail_bin(ns)] += 1;
        }
        if ns > self.max_ns || self.count == 0 {
            self.max_ns = ns;
            self.max_at = cycle;
        }
        self.count += 1;
        self.sum_ns += ns as f64;
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// Samples above the last bin.
    pub fn overflow(&self) -> u64 {
        self.overflow
    }

    pub fn max_ns(&self) -> u64 {
        self.max_ns
    }

    /// Cycle of the largest sample.
    pub fn max_at(&self) -> u64 {
        self.max_at
    }

    pub fn mean_ns(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            self.sum_ns / self.count as f64
        }
    }

    /// The `q`-quantile (0..=1) in µs: the upper edge of the bin that holds it (within
    /// 1 µs below 5 ms, within 9 % past it), never above the exact maximum.
    pub fn quantile_us(&self, q: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let rank = ((q * self.count as f64).ceil() as u64).clamp(1, self.count);
        let mut seen = 0;
        for (i, n) in self.bins.iter().enumerate() {
            seen += n;
            if seen >= rank {
                return ((i + 1) as f64).min(self.max_ns as f64 / 1000.0);
            }
        }
        for (i, n) in self.tail.iter().enumerate() {
            seen += n;
            if seen >= rank {
                return tail_edge_us(i).min(self.max_ns as f64 / 1000.0);
            }
        }
        self.max_ns as f64 / 1000.0
    }

    pub fn summary(&self) -> HistogramSummary {
        HistogramSummary {
            samples: self.count,
            mean_us: self.mean_ns() / 1000.0,
            p50_us: self.quantile_us(0.50),
            p99_us: self.quantile_us(0.99),
            p999_us: self.quantile_us(0.999),
            max_us: self.max_ns as f64 / 1000.0,
            max_at_cycle: self.max_at,
        }
    }

    /// Non-empty bins as (µs, count), for plots and side-by-side comparisons.
    pub fn nonzero_bins(&self) -> impl Iterator<Item = (usize, u64)> + '_ {
        self.bins
            .iter()
            .enumerate()
            .filter(|(_, n)| **n > 0)
            .map(|(i, n)| (i, *n))
    }
}

#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct HistogramSummary {
    pub samples: u64,
    pub mean_us: f64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
    pub max_at_cycle: u64,
}

/// Everything the runtime measures about keeping time.
#[derive(Debug, Clone, Default)]
pub struct TimingStats {
    pub cycles: u64,
    /// Cycles whose work ended after the next deadline.
    pub overruns: u64,
    /// Deadlines skipped to get back onto the period grid.
    pub skipped_periods: u64,
    pub wake_latency: Histogram,
    pub compute: Histogram,
    pub exchange: Histogram,
    /// Wake-up to wake-up.
    pub period: Histogram,
}

#[derive(Debug, Clone, Serialize)]
pub struct TimingSummary {
    pub cycles: u64,
    /// Wake-up latency distribution: (µs bin, count) for every non-empty 1 µs bin, and
    /// the count above the last bin.
    pub wake_latency_histogram_us: Vec<(usize, u64)>,
    pub wake_latency_overflow: u64,
    pub overruns: u64,
    pub overruns_per_10k: f64,
    pub skipped_periods: u64,
    pub wake_latency: HistogramSummary,
    pub compute: HistogramSummary,
    pub exchange: HistogramSummary,
    pub period: HistogramSummary,
}

impl TimingStats {
    pub fn summary(&self) -> TimingSummary {
        TimingSummary {
            cycles: self.cycles,
            wake_latency_histogram_us: self.wake_latency.nonzero_bins().collect(),
            wake_latency_overflow: self.wake_latency.overflow(),
            overruns: self.overruns,
            overruns_per_10k: if self.cycles == 0 {
                0.0
            } else {
                self.overruns as f64 * 1e4 / self.cycles as f64
            },
            skipped_periods: self.skipped_periods,
            wake_latency: self.wake_latency.summary(),
            compute: self.compute.summary(),
            exchange: self.exchange.summary(),
            period: self.period.summary(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tail_past_5_ms_keeps_its_percentiles() {
        // 10 000 samples: 9 980 of 100 µs, then 20 spread from 6 to 120 ms.
        let mut h = Histogram::new();
        for k in 0..9980 {
            h.add(100_000, k);
        }
        let tail: Vec<u64> = (0..20).map(|i| 6_000_000 + i * 6_000_000).collect();
        for (k, ns) in tail.iter().enumerate() {
            h.add(*ns as i64, 10_000 + k as u64);
        }
        // p99.9 is the 9 990th sample: the tail's 10th, 60 ms.
        let p999 = h.quantile_us(0.999);
        assert!(
            (60_000.0..=60_000.0 * 1.091).contains(&p999),
            "p99.9 {p999} µs against 60 000 µs"
        );
        // p99.95 is the 15th: 90 ms; the maximum is exact.
        let p9995 = h.quantile_us(0.9995);
        assert!((90_000.0..=90_000.0 * 1.091).contains(&p9995), "{p9995}");
        assert_eq!(h.summary().max_us, 120_000.0);
        // Below 5 ms, 1 µs bins as before: 100 µs reads as its bin's upper edge.
        assert_eq!(h.quantile_us(0.5), 101.0);
    }

    #[test]
    fn quantiles_come_from_the_bins_and_max_is_exact() {
        let mut h = Histogram::new();
        for i in 0..1000 {
            h.add(i * 1000 + 500, i as u64); // 0.5 µs .. 999.5 µs
        }
        h.add(7_654_321, 4242); // overflow
        assert_eq!(h.count(), 1001);
        assert_eq!(h.quantile_us(0.5), 501.0);
        assert_eq!(h.max_at(), 4242);
        assert_eq!(h.quantile_us(1.0), 7654.321);
        assert!((h.quantile_us(0.99) - 991.0).abs() <= 1.0);
    }
}
