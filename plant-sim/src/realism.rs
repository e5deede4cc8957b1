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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SimPlant;
    use config::{Preset, Source};
    use hal::DriveDevice;

    const PERIOD_NS: u64 = 1_000_000;

    fn preset(name: &str, sets: &[&str]) -> Preset {
        let source = Source::embedded(name).expect("embedded preset");
        let sets: Vec<String> = sets.iter().map(|s| (*s).to_owned()).collect();
        config::load(&source, &sets).unwrap_or_else(|e| panic!("{e}"))
    }

    /// The pendulum with no gravity and no friction: J = 1 kg·m², the torque is all
    /// the acceleration, and a known answer is a double integral.
    const FREE: [&str; 3] = [
        "plant.pendulum.gravity_m_s2=0.0",
        "plant.friction.0.coulomb=0.0",
        "plant.friction.0.stiction=0.0",
    ];

    fn sets<'a>(base: &[&'a str], more: &[&'a str]) -> Vec<&'a str> {
        base.iter().chain(more).copied().collect()
    }

    /// Runs `plant` for `periods` periods under `command(k)`; per period the counts read
    /// at its end (signed) and the true position and velocity.
    fn drive(
        plant: &mut SimPlant,
        periods: usize,
        command: impl Fn(usize) -> f64,
    ) -> (Vec<i64>, Vec<f64>, Vec<f64>) {
        let (mut counts, mut pos, mut vel) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..periods {
            let t = k as u64 * PERIOD_NS;
            plant.write(&[command(k)], t).expect("write");
            let mut raw = [0u32];
            plant.read(&mut raw, t + PERIOD_NS).expect("read");
            // A 32-bit counter: its raw bits are the signed count.
            counts.push(i64::from(raw[0] as i32));
            let (mut x, mut v) = ([0.0], [0.0]);
            plant.position(&mut x);
            plant.velocity(&mut v);
            pos.push(x[0]);
            vel.push(v[0]);
        }
        (counts, pos, vel)
    }

    #[test]
    fn the_counts_noise_rms_is_the_keys_value() {
        // At rest at 0 (friction holds the pendulum), noise of σ counts before the
        // floor to a count: the counts' spread about their mean is √(σ² + 1/12).
        for sigma in [0.5f64, 2.0] {
            let s = format!("plant.noise_counts={sigma}");
            let mut plant = SimPlant::from_preset(&preset("pendulum", &[&s])).expect("plant");
            let (counts, pos, _) = drive(&mut plant, 20_000, |_| 0.0);
            assert!(
                pos.iter().all(|&x| x == 0.0),
                "the pendulum must stay at rest"
            );
            let n = counts.len() as f64;
            let mean = counts.iter().map(|&c| c as f64).sum::<f64>() / n;
            let var = counts
                .iter()
                .map(|&c| (c as f64 - mean).powi(2))
                .sum::<f64>()
                / n;
            let want = (sigma * sigma + 1.0 / 12.0).sqrt();
            let rms = var.sqrt();
            assert!(
                (rms / want - 1.0).abs() < 0.03,
                "σ = {sigma}: rms {rms} vs {want}"
            );
        }
    }

    #[test]
    fn the_cyclic_error_has_the_keys_amplitude_on_its_period() {
        // The JTM10 driven back and forth (4 ± 2 V, about 0.1 m/s): the counts minus the true
        // position, regressed on sin and cos of 2π·counts/period, give the amplitude.
        let run = |amplitude: f64, period: f64| {
            let a = format!("plant.encoder.cyclic_counts={amplitude}");
            let p = format!("plant.encoder.cyclic_period_counts={period}");
            // One count rms of noise dithers the floor to a count, so that what is left
            // of the quantization does not correlate with the phase.
            let sets = [a.as_str(), p.as_str(), "plant.noise_counts=1.0"];
            let mut plant = SimPlant::from_preset(&preset("jtm10", &sets)).expect("plant");
            let spec = plant.encoder[0];
            let volts = |k: usize| 4.0 + 2.0 * (std::f64::consts::TAU * k as f64 / 1000.0).sin();
            let (counts, pos, _) = drive(&mut plant, 20_000, volts);
            let (mut s, mut c, mut n) = (0.0, 0.0, 0.0);
            for (k, x) in counts.iter().zip(&pos).skip(1000) {
                let exact = (x - spec.offset) * spec.counts_per_unit;
                // The floor's half count is a constant, uncorrelated with the phase.
                let residual = *k as f64 + 0.5 - exact;
                let phase = std::f64::consts::TAU * exact / period;
                s += residual * phase.sin();
                c += residual * phase.cos();
                n += 1.0;
            }
            (2.0 * s / n, 2.0 * c / n)
        };
        for (amplitude, period) in [(0.3, 4.0), (2.0, 20.0)] {
            let (sin, cos) = run(amplitude, period);
            assert!(
                (sin - amplitude).abs() < 0.05 * amplitude + 0.02,
                "{sin} vs {amplitude}"
            );
            assert!(cos.abs() < 0.05 * amplitude + 0.02, "cos term {cos}");
        }
        // Off: no correlation with the phase at all.
        let (sin, _) = run(0.0, 20.0);
        assert!(sin.abs() < 0.02, "{sin}");
    }

    #[test]
    fn a_torque_step_acts_exactly_n_periods_late_with_command_latency() {
        let step = |k: usize| if k >= 10 { 2.0 } else { 0.0 };
        let mut ideal = SimPlant::from_preset(&preset("pendulum", &FREE)).expect("plant");
        let (_, x0, _) = drive(&mut ideal, 200, step);
        for n in [1usize, 3, 8] {
            let key = format!("plant.drive.command_latency_periods={n}");
            let p = preset("pendulum", &sets(&FREE, &[&key]));
            let mut late = SimPlant::from_preset(&p).expect("plant");
            let (_, x, _) = drive(&mut late, 200, step);
            // Still at rest through the period the step reaches the motor, and then the
            // ideal plant's trajectory, bit for bit, n periods later.
            assert!(
                x[..10 + n].iter().all(|&v| v == 0.0),
                "n = {n}: moved early"
            );
            assert!(x[10 + n] != 0.0, "n = {n}: not moving after its latency");
            for k in 0..200 - n {
                assert_eq!(x[k + n], x0[k], "n = {n}, period {k}");
            }
        }
    }

    #[test]
    fn the_counts_are_n_periods_old_with_feedback_latency() {
        let step = |k: usize| if k >= 10 { 2.0 } else { 0.0 };
        let mut ideal = SimPlant::from_preset(&preset("pendulum", &FREE)).expect("plant");
        let (c0, _, _) = drive(&mut ideal, 200, step);
        for n in [1usize, 2, 5] {
            let key = format!("plant.drive.feedback_latency_periods={n}");
            let p = preset("pendulum", &sets(&FREE, &[&key]));
            let mut late = SimPlant::from_preset(&p).expect("plant");
            let (c, x, _) = drive(&mut late, 200, step);
            // The plant moves as the ideal one; its counts are those of n reads before
            // (the first read's until there are n).
            assert!(x[11] != 0.0);
            for k in 0..200 {
                assert_eq!(c[k], c0[k.saturating_sub(n)], "n = {n}, read {k}");
            }
            assert!(c.iter().zip(&c0).any(|(a, b)| a != b));
        }
    }

    #[test]
    fn the_current_loops_time_constant_is_one_over_two_pi_times_its_bandwidth() {
        // Under a torque step u on J = 1, the lagged velocity falls behind the ideal one
        // by u·τ·(1 − e^(−t/τ)) → u·τ: τ from the gap once the lag has settled.
        let u = 2.0;
        let mut ideal = SimPlant::from_preset(&preset("pendulum", &FREE)).expect("plant");
        let (_, _, v0) = drive(&mut ideal, 200, |_| u);
        for hz in [20.0, 100.0] {
            let key = format!("plant.drive.current_bandwidth_hz={hz}");
            let p = preset("pendulum", &sets(&FREE, &[&key]));
            let mut lagged = SimPlant::from_preset(&p).expect("plant");
            let (_, _, v) = drive(&mut lagged, 200, |_| u);
            let tau = (v0[199] - v[199]) / u;
            let want = 1.0 / (std::f64::consts::TAU * hz);
            assert!(
                (tau / want - 1.0).abs() < 0.01,
                "{hz} Hz: τ = {tau} vs {want}"
            );
            // And it is a lag: at one τ the torque has made 1 − 1/e of the step's
            // velocity gain over the ideal's ramp, not all of it.
            assert!(v[0] < v0[0]);
        }
    }

    #[test]
    fn the_cogging_harmonic_is_found_at_velocity_over_pitch() {
        // The JTM10 coasting under 4.5 V with 1 N of cogging on a 20 mm pitch: its
        // velocity ripples at v̄/pitch. The peak of the velocity's spectrum (a scan of
        // single-frequency DFTs) sits there, and there is none without cogging.
        let pitch = 0.02;
        let spectrum_peak = |cogging: f64| {
            let c = format!("plant.drive.cogging={cogging}");
            let p = format!("plant.drive.ripple_pitch_m={pitch}");
            let mut plant = SimPlant::from_preset(&preset("jtm10", &[&c, &p])).expect("plant");
            let (_, _, v) = drive(&mut plant, 6000, |_| 4.5);
            let v = &v[2000..];
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            let (mut best, mut best_f) = (0.0f64, 0.0);
            for i in 10..600 {
                let f = i as f64 * 0.05;
                let (mut re, mut im) = (0.0, 0.0);
                for (k, x) in v.iter().enumerate() {
                    let w = std::f64::consts::TAU * f * k as f64 * 1e-3;
                    re += (x - mean) * w.cos();
                    im += (x - mean) * w.sin();
                }
                let power = re * re + im * im;
                if power > best {
                    (best, best_f) = (power, f);
                }
            }
            (best_f, best.sqrt() / v.len() as f64, mean)
        };
        let (f, amplitude, mean) = spectrum_peak(1.0);
        let want = mean / pitch;
        assert!(
            (f / want - 1.0).abs() < 0.03,
            "peak at {f} Hz, v/pitch = {want} Hz"
        );
        let (_, none, _) = spectrum_peak(0.0);
        assert!(none < 0.01 * amplitude, "{none} vs {amplitude}");
    }

    #[test]
    fn the_dac_rounds_to_its_levels_within_its_range() {
        let lsb = 20.0 / 4096.0;
        assert_eq!(dac(0.0, 12, 10.0), 0.0);
        assert_eq!(dac(0.6 * lsb, 12, 10.0), lsb);
        assert_eq!(dac(-0.4 * lsb, 12, 10.0), 0.0);
        assert_eq!(dac(12.0, 12, 10.0), 10.0);
        for k in 0..1000 {
            let u = -9.0 + 0.018 * k as f64;
            let q = dac(u, 12, 10.0);
            assert!((q - u).abs() <= 0.5 * lsb + 1e-12);
            assert!(((q / lsb) - (q / lsb).round()).abs() < 1e-9);
        }
    }

    #[test]
    fn the_friction_spread_stays_in_its_bounds_and_differs_between_seeds() {
        let base = preset("faraman-at2", &[]).plant.friction;
        let frictions = |seed: u64, spread: f64| {
            let s = format!("plant.seed={seed}");
            let f = format!("plant.friction_spread={spread}");
            let plant = SimPlant::from_preset(&preset("faraman-at2", &[&s, &f])).expect("plant");
            [0, 1, 2].map(|i| plant.friction(i).expect("joint"))
        };
        let mut seen = Vec::new();
        for seed in 1..=20 {
            let f = frictions(seed, 0.2);
            for (i, fi) in f.iter().enumerate() {
                let dry = fi.coulomb / base[i].coulomb;
                assert!((0.8..=1.2).contains(&dry), "seed {seed} joint {i}: {dry}");
                assert!((fi.stiction / base[i].stiction - dry).abs() < 1e-12);
                let viscous = fi.viscous / base[i].viscous;
                assert!(
                    (0.8..=1.2).contains(&viscous),
                    "seed {seed} joint {i}: {viscous}"
                );
            }
            seen.push(f[0].coulomb);
        }
        seen.sort_by(f64::total_cmp);
        seen.dedup();
        assert_eq!(seen.len(), 20, "every seed its own plant");
        // Spread across the band, not huddled: the 20 draws cover most of it.
        let span = (seen[19] - seen[0]) / base[0].coulomb;
        assert!(span > 0.25, "{span}");
        // No spread: the table's friction exactly, whatever the seed.
        assert_eq!(frictions(7, 0.0)[1], base[1]);
    }

    #[test]
    fn a_delay_line_returns_what_it_took_n_passes_before() {
        let mut d = Delay::new(3, -1);
        let out: Vec<i32> = (0..8).map(|k| d.pass(k)).collect();
        assert_eq!(out, [-1, -1, -1, 0, 1, 2, 3, 4]);
        d.fill(9);
        assert_eq!(d.pass(0), 9);
        let mut none = Delay::new(0, 0);
        assert_eq!(none.pass(5), 5);
    }
}
