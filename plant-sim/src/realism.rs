//! The simulated hardware's departures from the ideal plant, per axis, each off by
//! default (`config::AxisRealism::IDEAL`) and then costing nothing on the drive's path:
//!
//! - the encoder: a cyclic (interpolation) error of the position before it is counted
//!   ([`cyclic_error`]; the white noise is `plant.noise_counts`);
//! - the drive: whole periods of command and feedback latency ([`Delay`], fixed rings),
//!   the current loop as a first-order lag ([`CurrentLoop`]), torque ripple and cogging
//!   on one spatial harmonic of the motor's position ([`Ripple`]), a voltage drive's DAC
//!   ([`dac`]);
//! - the transmission: a two-mass joint with backlash (`arm::Transmission`), the
//!   friction split between rotor and link ([`split_friction`]);
//! - the friction: a seeded spread per run ([`spread_friction`]).

use config::{AxisRealism, FrictionParams, MAX_LATENCY_PERIODS};
use hal::{EncoderSpec, MAX_AXES};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// A fixed delay line of whole periods: [`Self::pass`] returns what was passed
/// `periods` calls before (the fill value until then). No allocation.
#[derive(Debug, Clone, Copy)]
pub struct Delay<T> {
    buf: [T; MAX_LATENCY_PERIODS],
    periods: usize,
    head: usize,
}

impl<T: Copy> Delay<T> {
    /// A delay of `periods` (at most [`MAX_LATENCY_PERIODS`], validated), full of `fill`.
    pub fn new(periods: usize, fill: T) -> Self {
        Self {
            buf: [fill; MAX_LATENCY_PERIODS],
            periods: periods.min(MAX_LATENCY_PERIODS),
            head: 0,
        }
    }

    /// Takes this period's value and gives the one of `periods` periods ago.
    pub fn pass(&mut self, x: T) -> T {
        if self.periods == 0 {
            return x;
        }
        let out = core::mem::replace(&mut self.buf[self.head], x);
        self.head = (self.head + 1) % self.periods;
        out
    }

    /// Forgets what it holds: every slot `x`.
    pub fn fill(&mut self, x: T) {
        self.buf = [x; MAX_LATENCY_PERIODS];
        self.head = 0;
    }
}

/// The current (torque) loop as a first-order lag of bandwidth f: `τ̇ = 2πf·(u − τ)`,
/// stepped exactly over each integrator substep h (`α = 1 − e^(−2πf·h)`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurrentLoop {
    alpha: f64,
    made: f64,
}

impl CurrentLoop {
    pub const OFF: Self = Self {
        alpha: 0.0,
        made: 0.0,
    };

    /// A loop of `bandwidth_hz` (0: off) stepped every `substep_s`.
    pub fn new(bandwidth_hz: f64, substep_s: f64) -> Self {
        if bandwidth_hz > 0.0 {
            Self {
                alpha: 1.0 - (-std::f64::consts::TAU * bandwidth_hz * substep_s).exp(),
                made: 0.0,
            }
        } else {
            Self::OFF
        }
    }

    pub fn on(&self) -> bool {
        self.alpha > 0.0
    }

    /// One substep toward the command `u`; the torque made over that substep.
    pub fn follow(&mut self, u: f64) -> f64 {
        if self.alpha == 0.0 {
            return u;
        }
        self.made += self.alpha * (u - self.made);
        self.made
    }

    /// A drive that stops makes no torque.
    pub fn reset(&mut self) {
        self.made = 0.0;
    }
}

/// Torque ripple and cogging on one harmonic of the motor's position:
/// `τ = u·(1 + r·sin φ) + c·sin φ`, φ = 2π·x/period (x the encoder side's position in
/// joint units), `c` the cogging in command units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ripple {
    fraction: f64,
    cogging: f64,
    wavenumber: f64,
}

impl Ripple {
    pub const OFF: Self = Self {
        fraction: 0.0,
        cogging: 0.0,
        wavenumber: 0.0,
    };

    /// From an axis' realism; `per_newton` turns the cogging (a force at the motor)
    /// into command units.
    pub fn new(r: &AxisRealism, per_newton: f64) -> Self {
        if r.ripple() && r.ripple_period > 0.0 {
            Self {
                fraction: r.ripple_fraction,
                cogging: r.cogging * per_newton,
                wavenumber: std::f64::consts::TAU / r.ripple_period,
            }
        } else {
            Self::OFF
        }
    }

    pub fn on(&self) -> bool {
        self.wavenumber > 0.0
    }

    /// The torque made from `u` at position `x`.
    pub fn apply(&self, u: f64, x: f64) -> f64 {
        if self.wavenumber == 0.0 {
            return u;
        }
        let s = (self.wavenumber * x).sin();
        u * (1.0 + self.fraction * s) + self.cogging * s
    }
}

/// The cyclic error the encoder adds at position `x`, in position units: an amplitude
/// of `counts` on a period of `period_counts`.
pub fn cyclic_error(spec: &EncoderSpec, x: f64, counts: f64, period_counts: f64) -> f64 {
    let c = (x - spec.offset) * spec.counts_per_unit;
    counts * spec.resolution() * (std::f64::consts::TAU * c / period_counts).sin()
}

/// A DAC of `bits` over ±`range`: the nearest of its levels, within its range.
pub fn dac(u: f64, bits: u32, range: f64) -> f64 {
    let lsb = 2.0 * range / (2.0f64).powi(bits as i32);
    ((u / lsb).round() * lsb).clamp(-range, range)
}

/// The friction of each axis for this run: the table's, each axis' dry levels and
/// viscous coefficient scaled by factors drawn uniformly in [1 − s, 1 + s] (s the
/// axis' `friction_spread`), from a stream of `seed` of its own (the sensor noise's
/// draws are unchanged). Axes without a spread are not drawn for.
pub fn spread_friction(
    friction: &[FrictionParams; MAX_AXES],
    realism: &[AxisRealism; MAX_AXES],
    axes: usize,
    seed: u64,
) -> [FrictionParams; MAX_AXES] {
    let mut out = *friction;
    if realism[..axes].iter().all(|r| r.friction_spread == 0.0) {
        return out;
    }
    // A stream apart from the noise's (`Pcg64Mcg::seed_from_u64(seed)`).
    let mut rng = Pcg64Mcg::seed_from_u64(seed ^ 0x5eed_f41c_7104_0000);
    for i in 0..axes {
        let s = realism[i].friction_spread;
        if s == 0.0 {
            continue;
        }
        let dry = 1.0 + s * rng.random_range(-1.0..=1.0);
        let viscous = 1.0 + s * rng.random_range(-1.0..=1.0);
        out[i].coulomb *= dry;
        out[i].stiction *= dry;
        out[i].viscous *= viscous;
    }
    out
}

/// Splits a joint's friction between the rotor (`motor_fraction` of every level) and
/// the link (the rest): (motor, link).
pub fn split_friction(f: &FrictionParams, motor_fraction: f64) -> (FrictionParams, FrictionParams) {
    let part = |k: f64| FrictionParams {
        coulomb: f.coulomb * k,
        stiction: f.stiction * k,
        viscous: f.viscous * k,
        stribeck_velocity: f.stribeck_velocity,
    };
    (part(motor_fraction), part(1.0 - motor_fraction))
}
