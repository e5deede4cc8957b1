//! Simulated runs for the offline tools (`tdcctl reproduce`, `tune`, `sweep`): a preset
//! run to its end on the in-process simulator, in lockstep, every cycle kept, and the
//! figures each tool compares.

use config::{Preset, Source};
use hal::InProcess;
use plant_sim::SimPlant;

use crate::analysis;
use controller::cycle::{Controller, CycleRecord, NoClock, StartError, TrackingStats};

/// Why an offline run or a measurement on it could not be made.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LabError {
    /// The preset or an override was refused (the message names file, key and value).
    #[error(transparent)]
    Config(#[from] config::ConfigError),
    /// The simulated drive could not be built from the preset.
    #[error("preset {preset}: simulated drive: {message}")]
    Drive { preset: String, message: String },
    /// The controller refused to start on it.
    #[error("preset {preset}: {source}")]
    Start {
        preset: String,
        #[source]
        source: StartError,
    },
    /// The run does not allow the measurement asked of it.
    #[error("{0}")]
    Measure(String),
}

/// The overrides that make any preset an offline run: lockstep, the plant linked in.
pub const OFFLINE: [&str; 2] = [
    "runtime.mode=\"lockstep\"",
    "runtime.backend=\"in-process\"",
];

/// Loads `source` with `overrides` (each `KEY=VALUE`, validated as `--set` is), as an
/// offline run.
pub fn load(source: &Source, overrides: &[String]) -> Result<Preset, LabError> {
    let mut all: Vec<String> = OFFLINE.iter().map(|s| (*s).to_owned()).collect();
    all.extend(overrides.iter().cloned());
    Ok(config::load(source, &all)?)
}

/// How closely a TDCGE run's measured response follows eq. (20).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Eq20Check {
    /// |measured / eq. (20) − 1| at its worst over the bins compared.
    pub worst: f64,
    /// Bins compared (those where ε has at least 1 % of its largest density in the
    /// band: the trajectory's harmonics), of the bins in (0, up_to].
    pub bins: usize,
    pub of: usize,
    /// Segment length, cycles.
    pub seg: usize,
}

/// One finished run.
#[derive(Debug, Clone)]
pub struct Run {
    pub preset: Preset,
    pub records: Vec<CycleRecord>,
    pub stats: TrackingStats,
    /// Why the run ended early (a trip, a drive error), if it did.
    pub failure: Option<String>,
}

/// A joint's figures over the evaluated part of a run (from `evaluate_from_s`), SI.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Figures {
    pub max_abs_error: f64,
    pub mean_abs_error: f64,
    /// The command's total variation per second ([`analysis::chattering_per_s`]).
    pub chattering_per_s: f64,
    /// The tracking error's jitter around its 11-cycle moving average
    /// ([`analysis::high_frequency_rms`]), in encoder increments.
    pub noise_increments: f64,
    pub peak_command: f64,
}

/// Runs the preset (loaded with [`load`]) for its `controller.duration_s`.
pub fn simulate(preset: &Preset) -> Result<Run, LabError> {
    let server = SimPlant::server(preset, None).map_err(|e| LabError::Drive {
        preset: preset.name().to_owned(),
        message: e.to_string(),
    })?;
    let mut ctl =
        Controller::connect(preset, InProcess::new(server)).map_err(|source| LabError::Start {
            preset: preset.name().to_owned(),
            source,
        })?;
    let cycles = (preset.controller.duration_s / preset.controller.period_s).round() as usize;
    let mut records = Vec::with_capacity(cycles);
    let mut failure = None;
    for _ in 0..cycles {
        match ctl.cycle(&NoClock) {
            Ok(r) => records.push(r),
            Err(e) => {
                failure = Some(e.to_string());
                break;
            }
        }
        if let Some(trip) = ctl.trip() {
            failure = Some(format!("envelope: {trip}"));
            break;
        }
    }
    Ok(Run {
        preset: *preset,
        stats: *ctl.stats(),
        records,
        failure,
    })
}

impl Run {
    /// The records from `evaluate_from_s` on.
    pub fn evaluated(&self) -> &[CycleRecord] {
        let from = self.preset.controller.evaluate_from_s;
        let start = self.records.partition_point(|r| r.t_s < from);
        &self.records[start..]
    }

    /// One value per evaluated cycle.
    pub fn series(&self, f: impl Fn(&CycleRecord) -> f64) -> Vec<f64> {
        self.evaluated().iter().map(f).collect()
    }

    /// The figures of joint `i`.
    pub fn figures(&self, i: usize) -> Figures {
        let l = self.preset.controller.period_s;
        let command = self.series(|r| r.command[i]);
        let error = self.series(|r| r.error[i]);
        let increment = self.preset.drive.axis[i].encoder.resolution();
        Figures {
            max_abs_error: self.stats.joint[i].max_abs_error,
            mean_abs_error: self.stats.mean_abs_error(i),
            chattering_per_s: analysis::chattering_per_s(&command, l),
            noise_increments: analysis::high_frequency_rms(&error, 11) / increment,
            peak_command: self.stats.joint[i].peak_command,
        }
    }
}

impl Run {
    /// The law's sliding variable s(k) = ė + K_D·e + K_P·∫e dt of joint `i` at every
    /// cycle run, rebuilt from the records as the law computes it (ė = θ̇d − θ̂̇, the
    /// integral from the first cycle).
    pub fn sliding(&self, i: usize) -> Vec<f64> {
        let g = &self.preset.controller.joint[i];
        let l = self.preset.controller.period_s;
        let mut integral = 0.0;
        self.records
            .iter()
            .map(|r| {
                integral += r.error[i] * l;
                (r.reference_vel[i] - r.velocity[i]) + g.k_d * r.error[i] + g.k_p * integral
            })
            .collect()
    }

    /// ṡ = ë + K_D·ė + K_P·e of joint `i` over the evaluated cycles, by the difference of
    /// [`sliding`](Self::sliding): ε of eq. (12) under TDC, −ε̃ of eq. (14) under TDCGE.
    pub fn error_dynamics(&self, i: usize) -> Vec<f64> {
        let l = self.preset.controller.period_s;
        let s = self.sliding(i);
        let start = self.records.len() - self.evaluated().len();
        (start.max(1)..s.len())
            .map(|k| (s[k] - s[k - 1]) / l)
            .collect()
    }

    /// Under TDCGE, the TDE error ε and the estimation error ε̃ of joint `i` over the
    /// evaluated cycles: ε̃ = −ṡ (eq. 14), ε = ε̂ − ε̃ (ε̃ ≜ ε̂ − ε), ε̂ = K_GE·s (eq. 18).
    pub fn estimation_errors(&self, i: usize) -> (Vec<f64>, Vec<f64>) {
        let tilde: Vec<f64> = self.error_dynamics(i).iter().map(|d| -d).collect();
        let start = self.records.len() - tilde.len();
        let eps = self.records[start..]
            .iter()
            .zip(&tilde)
            .map(|(r, t)| r.eps_hat[i] - t)
            .collect();
        (eps, tilde)
    }

    /// The frequency response ε → ε̃ of joint `i` measured from a TDCGE run (eq. 20):
    /// H1 over segments of one period of the trajectory each, unwindowed, so that its
    /// harmonics fall on the bins without leakage. Returns the response and the segment,
    /// cycles. Refused for a run of another law, or one that evaluates less than a
    /// period.
    pub fn measured_eq20(&self, i: usize) -> Result<(analysis::Response, usize), LabError> {
        let c = &self.preset.controller;
        if c.law != config::LawKind::Tdcge || c.joint[i].k_ge <= 0.0 {
            return Err(LabError::Measure(format!(
                "eq. (20) is the gradient estimator's: this run's law is {}",
                c.law.name()
            )));
        }
        let (eps, tilde) = self.estimation_errors(i);
        let period = std::f64::consts::TAU / self.preset.trajectory.omega_rad_s;
        let seg = (period / c.period_s).round() as usize;
        if seg < 8 || eps.len() < seg {
            return Err(LabError::Measure(format!(
                "eq. (20) is measured over one period of the trajectory ({period:.3} s): the run \
                 evaluates {:.3} s",
                eps.len() as f64 * c.period_s
            )));
        }
        let r = analysis::response(
            &eps,
            &tilde,
            1.0 / c.period_s,
            seg,
            analysis::Window::Rectangular,
        );
        Ok((r, seg))
    }

    /// [`measured_eq20`](Self::measured_eq20) against eq. (20) for 0 < ω ≤ `up_to`
    /// rad/s, at the bins where the response is measured: where ε has at least 1 % of
    /// its largest density in the band (the trajectory's harmonics; between them the
    /// ratio is of leakage, not of the estimator).
    pub fn eq20_check(&self, i: usize, up_to: f64) -> Result<Eq20Check, LabError> {
        let k_ge = self.preset.controller.joint[i].k_ge;
        let (r, seg) = self.measured_eq20(i)?;
        let mut check = Eq20Check {
            worst: 0.0,
            bins: 0,
            of: 0,
            seg,
        };
        let band = |k: usize| {
            let w = std::f64::consts::TAU * r.freq_hz[k];
            w > 0.0 && w <= up_to
        };
        let peak = (0..r.freq_hz.len())
            .filter(|k| band(*k))
            .map(|k| r.input_psd[k])
            .fold(0.0, f64::max);
        for k in 0..r.freq_hz.len() {
            if !band(k) {
                continue;
            }
            let w = std::f64::consts::TAU * r.freq_hz[k];
            check.of += 1;
            if r.input_psd[k] >= 0.01 * peak {
                check.bins += 1;
                check.worst = check
                    .worst
                    .max((r.magnitude[k] / analysis::eq20(w, k_ge) - 1.0).abs());
            }
        }
        Ok(check)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pendulum(sets: &[&str]) -> Run {
        let source = Source::embedded("pendulum").expect("embedded");
        let sets: Vec<String> = sets.iter().map(|s| (*s).to_owned()).collect();
        simulate(&load(&source, &sets).expect("preset")).expect("run")
    }

    #[test]
    fn the_measured_gradient_estimator_is_eq20_within_3_percent_up_to_50_rad_s() {
        for k_ge in [50, 100] {
            let run = pendulum(&[
                "controller.law=\"tdcge\"",
                &format!("controller.joint.0.k_ge_per_s={k_ge}"),
            ]);
            assert!(run.failure.is_none());
            let c = run.eq20_check(0, 50.0).unwrap();
            // The odd harmonics of the 0.25 Hz trajectory up to 50 rad/s: 16 bins.
            assert!(c.bins >= 12, "K_GE {k_ge}: only {} bins compared", c.bins);
            assert!(c.worst < 0.03, "K_GE {k_ge}: {:.2} % off", c.worst * 100.0);
        }
    }

    #[test]
    fn eq20_is_not_measured_on_a_run_without_the_estimator_nor_on_one_too_short() {
        let tdc = pendulum(&["controller.law=\"tdc\""]);
        assert!(
            tdc.eq20_check(0, 50.0)
                .unwrap_err()
                .to_string()
                .contains("law is tdc")
        );
        let short = pendulum(&["controller.law=\"tdcge\"", "controller.duration_s=3.0"]);
        let e = short.eq20_check(0, 50.0).unwrap_err().to_string();
        assert!(e.contains("one period of the trajectory"), "{e}");
    }

    #[test]
    fn the_chattering_of_the_loop_is_the_analysis_of_its_commands() {
        let run = pendulum(&[]);
        let l = run.preset.controller.period_s;
        let u = run.series(|r| r.command[0]);
        let a = analysis::chattering_per_s(&u, l);
        let b = run.stats.chattering_per_s(0, l);
        assert!(a > 1000.0 && (a - b).abs() < 1e-9 * a, "{a} against {b}");
    }

    #[test]
    fn the_sliding_variable_rebuilt_from_the_records_is_the_law_s() {
        // ε̂ = K_GE·s: the records' ε̂ over K_GE is the law's own s, bit for bit up to
        // the one division.
        let run = pendulum(&["controller.law=\"tdcge\""]);
        let k_ge = run.preset.controller.joint[0].k_ge;
        for (r, s) in run.records.iter().zip(run.sliding(0)) {
            assert!((r.eps_hat[0] / k_ge - s).abs() <= 1e-12 * s.abs().max(1e-9));
        }
    }

    /// Each preset under TDCGE, and under TDCGS with `mbar_stick` = 2·M̄ (within the
    /// stability bound where the plant has one).
    pub(crate) fn stick_pair(name: &str) -> (Run, Run) {
        let source = Source::embedded(name).expect("embedded");
        let ge = simulate(&load(&source, &["controller.law=\"tdcge\"".into()]).unwrap()).unwrap();
        let p = &ge.preset;
        let mut sets = vec!["controller.law=\"tdcgs\"".to_owned()];
        for j in 0..p.axes() {
            let mut m = 2.0 * p.controller.joint[j].mbar;
            if let Some(bound) = p.plant.model.command_inertia() {
                m = m.min(0.95 * 2.0 * bound);
            }
            sets.push(format!("controller.joint.{j}.mbar_stick={m:?}"));
        }
        let gs = simulate(&load(&source, &sets).unwrap()).unwrap();
        (ge, gs)
    }

    #[test]
    fn tdcgs_halves_tdcge_s_error_on_every_preset_with_as_little_chattering() {
        for name in ["pendulum", "jtm10", "faraman-at2"] {
            let (ge, gs) = stick_pair(name);
            assert!(ge.failure.is_none() && gs.failure.is_none(), "{name}");
            for j in 0..ge.preset.axes() {
                let (a, b) = (ge.figures(j), gs.figures(j));
                assert!(
                    b.max_abs_error < 0.55 * a.max_abs_error,
                    "{name} joint {j}: {b:?} against {a:?}"
                );
                assert!(
                    b.chattering_per_s < 1.05 * a.chattering_per_s,
                    "{name} joint {j}: {b:?} against {a:?}"
                );
            }
        }
    }

    #[test]
    fn the_tde_error_of_tdc_is_what_the_estimator_of_tdcge_cancels_at_low_frequency() {
        // Fig. 6: below K_GE, TDCGE's ε̃ has far less power than TDC's ε.
        let fs = 1000.0;
        let tdc = pendulum(&["controller.law=\"tdc\""]);
        let ge = pendulum(&[
            "controller.law=\"tdcge\"",
            "controller.joint.0.k_ge_per_s=100",
        ]);
        let low = |x: &[f64]| {
            let s = analysis::psd(x, fs, 2048);
            s.freq_hz
                .iter()
                .zip(&s.value)
                .filter(|(f, _)| std::f64::consts::TAU * **f < 20.0)
                .map(|(_, v)| v)
                .sum::<f64>()
        };
        let (_, tilde) = ge.estimation_errors(0);
        let (eps, ratio) = (low(&tdc.error_dynamics(0)), low(&tilde));
        assert!(ratio < 0.1 * eps, "ε̃ {ratio:e} against ε {eps:e}");
    }
}
