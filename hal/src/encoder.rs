//! Encoder counts ↔ SI positions, in one place.
//!
//! A rotary encoder of `lines` lines read in quadrature gives `4 × lines` counts per
//! revolution of the shaft it sits on; on a motor behind a `gear_ratio`:1 gearbox that
//! is `4 × lines × gear_ratio` counts per revolution of the joint. A linear encoder
//! gives one count per `resolution_m`. Drives report a wrapping counter of
//! `counter_bits` bits; [`EncoderDecoder`] unwraps it, so a joint can turn any number
//! of times without a jump.

use core::f64::consts::TAU;

/// The fixed relation between counts and joint position for one axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EncoderSpec {
    /// Counts per rad (rotary) or per m (linear) at the joint.
    pub counts_per_unit: f64,
    /// +1 or −1: the direction in which counts increase.
    pub sign: f64,
    /// Joint position (rad or m) at count zero.
    pub offset: f64,
    /// Width of the drive's counter, 2..=32 bits.
    pub counter_bits: u32,
}

impl EncoderSpec {
    /// A quadrature rotary encoder on the motor shaft behind a gearbox.
    pub fn rotary(lines: u32, gear_ratio: f64) -> Self {
        Self {
            counts_per_unit: 4.0 * f64::from(lines) * gear_ratio / TAU,
            sign: 1.0,
            offset: 0.0,
            counter_bits: 32,
        }
    }

    /// A rotary encoder of `counts_per_motor_rev` counts per motor revolution (lines ×
    /// counts per line) behind a gearbox.
    pub fn rotary_counts(counts_per_motor_rev: f64, gear_ratio: f64) -> Self {
        Self {
            counts_per_unit: counts_per_motor_rev * gear_ratio / TAU,
            sign: 1.0,
            offset: 0.0,
            counter_bits: 32,
        }
    }

    /// A linear encoder of the given resolution (m per count).
    pub fn linear(resolution_m: f64) -> Self {
        Self {
            counts_per_unit: 1.0 / resolution_m,
            sign: 1.0,
            offset: 0.0,
            counter_bits: 32,
        }
    }

    /// The size of one count, rad or m.
    pub fn resolution(&self) -> f64 {
        1.0 / self.counts_per_unit
    }

    /// The absolute count a perfect encoder shows at `position` (plant side).
    pub fn counts_at(&self, position: f64) -> i64 {
        (self.sign * (position - self.offset) * self.counts_per_unit).floor() as i64
    }

    /// The value of the drive's wrapping counter for an absolute count.
    pub fn raw_of(&self, counts: i64) -> u32 {
        (counts as u64 & self.counter_mask()) as u32
    }

    /// Joint position of an absolute (unwrapped) count.
    pub fn position_of(&self, counts: i64) -> f64 {
        self.sign * counts as f64 / self.counts_per_unit + self.offset
    }

    fn counter_mask(&self) -> u64 {
        (1u64 << self.counter_bits) - 1
    }

    /// Signed difference of two raw counter values, taking the shorter way round.
    fn delta(&self, from: u32, to: u32) -> i64 {
        let shift = 64 - self.counter_bits;
        ((u64::from(to).wrapping_sub(u64::from(from)) << shift) as i64) >> shift
    }

    /// Sign-extends a raw counter value.
    fn signed(&self, raw: u32) -> i64 {
        let shift = 64 - self.counter_bits;
        ((u64::from(raw) << shift) as i64) >> shift
    }
}

/// Unwraps a drive's counter into a position. The counter must not move more than half
/// its range between two samples (at 1 kHz on a 32-bit counter that is never).
#[derive(Debug, Clone, Copy)]
pub struct EncoderDecoder {
    spec: EncoderSpec,
    last_raw: Option<u32>,
    counts: i64,
}

impl EncoderDecoder {
    pub const fn new(spec: EncoderSpec) -> Self {
        Self {
            spec,
            last_raw: None,
            counts: 0,
        }
    }

    pub fn spec(&self) -> &EncoderSpec {
        &self.spec
    }

    /// Takes one raw sample and returns the joint position, rad or m. The first sample
    /// is read as a signed counter value.
    pub fn decode(&mut self, raw: u32) -> f64 {
        self.counts = match self.last_raw {
            None => self.spec.signed(raw),
            Some(last) => self.counts + self.spec.delta(last, raw),
        };
        self.last_raw = Some(raw);
        self.spec.position_of(self.counts)
    }

    /// The unwrapped count of the last sample.
    pub fn counts(&self) -> i64 {
        self.counts
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faraman_joint_resolution_matches_the_paper() {
        // Section 4.2: 2048 lines, quadrature, 120:1 → 3.66e-4 deg per count.
        let spec = EncoderSpec::rotary(2048, 120.0);
        let deg = spec.resolution().to_degrees();
        assert!((deg - 3.662e-4).abs() < 1e-6, "{deg}");
    }

    #[test]
    fn round_trip_is_within_one_count() {
        let mut spec = EncoderSpec::rotary(2048, 120.0);
        spec.sign = -1.0;
        spec.offset = 0.3;
        for i in -1000..1000 {
            let x = f64::from(i) * 0.01234;
            let mut dec = EncoderDecoder::new(spec);
            let back = dec.decode(spec.raw_of(spec.counts_at(x)));
            assert!(
                (back - x).abs() <= spec.resolution() * 1.000001,
                "{x} -> {back}"
            );
        }
    }

    #[test]
    fn counter_wrap_around_is_unwrapped() {
        for bits in [16, 32] {
            let mut spec = EncoderSpec::linear(1e-6);
            spec.counter_bits = bits;
            let mut dec = EncoderDecoder::new(spec);
            // Sweep 3.5 counter ranges forward and back again in steps below half the
            // range, so the raw counter wraps several times each way.
            let range = 1i64 << bits;
            let step = range / 7;
            let mut counts = -5i64;
            let mut seen = Vec::new();
            for _ in 0..25 {
                seen.push((counts, dec.decode(spec.raw_of(counts))));
                counts += step;
            }
            for _ in 0..40 {
                seen.push((counts, dec.decode(spec.raw_of(counts))));
                counts -= step;
            }
            for (c, x) in seen {
                assert!(
                    (x - spec.position_of(c)).abs() < 1e-12,
                    "bits {bits}: {c} -> {x}"
                );
            }
            assert!(dec.counts() < -range, "went below the counter's range");
        }
    }
}
