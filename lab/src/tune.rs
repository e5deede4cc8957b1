//! `tdcctl tune`: section 3.3's design procedure on the simulated plant of a preset, per
//! joint, written as a preset with a report of every trial.
//!
//! The measures (README, "Tuning"): the *noise* of a response is the RMS of the tracking
//! error around its 11-cycle moving average, in encoder increments (pure quantization is
//! 1/√12 ≈ 0.29); the *chattering* of a command is its total variation per second. The
//! rule, per joint, the other joints at their current gains, every run the full preset:
//!
//! 1. L is the preset's period.
//! 2. The desired error dynamics: ζ = 1 (critical damping, as the paper) and the preset's
//!    ω_n, unless `--natural-frequency` gives another; after step 4, ω_n is raised by √2
//!    while the limits below hold and the error falls (not with `--natural-frequency`).
//! 3. The M̄ ladder, under TDC: from the stability bound / 64 (or the preset's / 16) up
//!    by √2 while the response is not noisy (noise ≤ `--noise-max`), the run completes
//!    and the error still falls.
//! 4. On every rung, K_GE under TDCGE from 5/s up by √2 while, besides, the command does
//!    not chatter more than the budget ("the highest possible value without control
//!    chatter"); the pair with the least error is kept.
//!
//! The chattering budget of a joint is `--chatter-max`, or else what the preset's own
//! gains chatter. Then all joints run together with the tuned gains, and a joint over
//! its budget there steps its K_GE back until none is. The tuned set is written only if
//! every joint then tracks at least as well as with the preset's own gains; otherwise
//! the preset's gains are written back untouched, and the report says so.

use std::fmt::Write as _;
use std::path::Path;

use crate::sim::{self, Figures, Run};
use config::Source;

use crate::figure::{self, Series};
use crate::offline::{self, Progress};

#[derive(Debug)]
pub struct Args {
    pub base: offline::Base,
    pub out: std::path::PathBuf,
    pub noise_max: f64,
    pub chatter_max: Option<f64>,
    pub natural_frequency: Option<f64>,
}

/// One joint's gains as the preset writes them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    pub mbar: f64,
    pub wn: f64,
    pub zeta: f64,
    pub k_ge: f64,
}

struct Trial {
    step: &'static str,
    joint: usize,
    gains: Gains,
    figures: Option<Figures>,
    verdict: String,
}

struct Tuner<'a> {
    source: &'a Source,
    base: Vec<String>,
    joints: Vec<Gains>,
    trials: Vec<Trial>,
    progress: Progress,
}

fn sets(law: &str, joints: &[Gains]) -> Vec<String> {
    let mut s = vec![format!("controller.law=\"{law}\"")];
    for (i, g) in joints.iter().enumerate() {
        s.push(format!("controller.joint.{i}.mbar={:?}", g.mbar));
        s.push(format!(
            "controller.joint.{i}.natural_frequency_rad_s={:?}",
            g.wn
        ));
        s.push(format!("controller.joint.{i}.damping_ratio={:?}", g.zeta));
        if g.k_ge > 0.0 {
            s.push(format!("controller.joint.{i}.k_ge_per_s={:?}", g.k_ge));
        }
    }
    s
}

impl Tuner<'_> {
    /// One full run with `joints`; `Err` says why it could not run (a refused gain).
    fn run(&mut self, law: &str, joints: &[Gains]) -> Result<Run, String> {
        let mut all = self.base.clone();
        all.extend(sets(law, joints));
        let preset = sim::load(self.source, &all).map_err(|e| e.to_string())?;
        if offline::interrupted() {
            offline::exit_interrupted("tune", "nothing written");
        }
        self.progress.tick(1);
        sim::simulate(&preset).map_err(|e| e.to_string())
    }

    /// Raises one gain of joint `j` by √2 from `start` while the limits hold; returns
    /// the best figures seen (None if not one trial passed).
    #[allow(clippy::too_many_arguments)]
    fn raise(
        &mut self,
        step: &'static str,
        law: &str,
        j: usize,
        start: f64,
        set: fn(&mut Gains, f64),
        noise_max: f64,
        chatter_max: f64,
        mut best: Option<(Gains, Figures)>,
    ) -> Option<(Gains, Figures)> {
        let mut value = start;
        let mut last_error = f64::INFINITY;
        for _ in 0..40 {
            let mut joints = self.joints.clone();
            set(&mut joints[j], value);
            let gains = joints[j];
            let (figures, verdict) = match self.run(law, &joints) {
                Err(e) => (None, format!("refused: {e}")),
                Ok(run) if run.failure.is_some() => (
                    Some(run.figures(j)),
                    format!("ended early: {}", run.failure.unwrap_or_default()),
                ),
                Ok(run) => {
                    let f = run.figures(j);
                    let verdict = if f.noise_increments > noise_max {
                        format!("noisy: {:.3} > {noise_max} increments", f.noise_increments)
                    } else if f.chattering_per_s > chatter_max {
                        format!("chatters: {:.1} > {chatter_max:.1} /s", f.chattering_per_s)
                    } else if f.max_abs_error >= last_error {
                        "the error no longer falls".to_owned()
                    } else {
                        String::new()
                    };
                    (Some(f), verdict)
                }
            };
            let pass = verdict.is_empty();
            self.trials.push(Trial {
                step,
                joint: j,
                gains,
                figures,
                verdict: if pass { "kept".into() } else { verdict },
            });
            if !pass {
                break;
            }
            let f = figures.expect("a kept trial ran");
            last_error = f.max_abs_error;
            if best.is_none_or(|(_, b)| f.max_abs_error < b.max_abs_error) {
                best = Some((gains, f));
            }
            value *= std::f64::consts::SQRT_2;
        }
        best
    }
}

fn gains_of(run: &Run) -> Vec<Gains> {
    let c = &run.preset.controller;
    (0..run.preset.axes())
        .map(|i| {
            let g = &c.joint[i];
            let wn = g.k_p.sqrt();
            Gains {
                mbar: g.mbar,
                wn,
                zeta: g.k_d / (2.0 * wn),
                k_ge: g.k_ge,
            }
        })
        .collect()
}

pub fn run(args: &Args) -> Result<u8, String> {
    offline::watch_interrupt();
    if !(args.noise_max.is_finite() && args.noise_max > 0.0) {
        return Err(format!(
            "--noise-max {}: must be a positive number of increments",
            args.noise_max
        ));
    }
    if let Some(c) = args.chatter_max
        && !(c.is_finite() && c > 0.0)
    {
        return Err(format!(
            "--chatter-max {c}: must be positive (command unit per s)"
        ));
    }
    if let Some(w) = args.natural_frequency
        && !(w.is_finite() && w > 0.0)
    {
        return Err(format!("--natural-frequency {w}: must be positive, rad/s"));
    }
    let source = args.base.source()?;
    let start_preset = sim::load(&source, &args.base.set).map_err(|e| e.to_string())?;
    let c = &start_preset.controller;
    let period = std::f64::consts::TAU / start_preset.trajectory.omega_rad_s;
    if c.duration_s - c.evaluate_from_s < period {
        return Err(format!(
            "{}: controller.duration_s = {} with evaluate_from_s = {} evaluates less than one period \
             of the trajectory ({period:.3} s): the noise and chattering measures need at least one",
            source.label, c.duration_s, c.evaluate_from_s
        ));
    }
    std::fs::create_dir_all(&args.out).map_err(|e| {
        format!(
            "--out {}: cannot create the folder: {e}",
            args.out.display()
        )
    })?;
    let axes = start_preset.axes();
    let mut tuner = Tuner {
        source: &source,
        base: args.base.set.clone(),
        joints: Vec::new(),
        trials: Vec::new(),
        progress: Progress::new("tune", 0),
    };
    // The preset's own gains under TDCGE (TDC's for a preset without K_GE): the first
    // candidate, and the chattering budget.
    let start = sim::simulate(&start_preset).map_err(|e| e.to_string())?;
    if let Some(f) = &start.failure {
        return Err(format!(
            "{}: the preset's own run ended early: {f}",
            source.label
        ));
    }
    let mut joints = gains_of(&start);
    let budget: Vec<f64> = (0..axes)
        .map(|j| {
            args.chatter_max
                .unwrap_or(start.figures(j).chattering_per_s)
        })
        .collect();
    let noise_max = args.noise_max;
    for j in 0..axes {
        if let Some(w) = args.natural_frequency {
            joints[j].wn = w;
        }
        joints[j].zeta = 1.0;
    }
    tuner.joints = joints.clone();
    let bound = start_preset.plant.model.command_inertia();
    for j in 0..axes {
        // Step 3: the M̄ ladder under TDC, up to a noisy response.
        let from = match bound {
            Some(m) => 2.0 * m / 64.0,
            None => joints[j].mbar / 16.0,
        };
        tuner.joints[j].k_ge = 0.0;
        let first = tuner.trials.len();
        tuner.raise(
            "3: M̄ (TDC)",
            "tdc",
            j,
            from,
            |g, v| g.mbar = v,
            noise_max,
            f64::INFINITY,
            None,
        );
        let ladder: Vec<f64> = tuner.trials[first..]
            .iter()
            .filter(|t| t.verdict == "kept")
            .map(|t| t.gains.mbar)
            .collect();
        // Step 4 on every rung: K_GE up to the chattering budget; "when M̄ is lowered
        // to filter the noise, one can increase K_GE as much as possible".
        let mut best: Option<(Gains, Figures)> = None;
        for mbar in ladder {
            tuner.joints[j].mbar = mbar;
            tuner.joints[j].k_ge = 0.0;
            best = tuner.raise(
                "4: K_GE (TDCGE)",
                "tdcge",
                j,
                5.0,
                |g, v| g.k_ge = v,
                noise_max,
                budget[j],
                best,
            );
        }
        let chosen = best.map_or(joints[j], |(g, _)| g);
        tuner.joints[j] = chosen;
        // Step 2 revisited: ω_n raised by √2 from the preset's while the limits hold and
        // the error falls (the desired dynamics as fast as the noise allows).
        if args.natural_frequency.is_none() {
            let from = chosen.wn * std::f64::consts::SQRT_2;
            if let Some((g, _)) = tuner.raise(
                "2: ω_n (TDCGE)",
                "tdcge",
                j,
                from,
                |g, v| g.wn = v,
                noise_max,
                budget[j],
                best,
            ) {
                tuner.joints[j] = g;
            }
        }
    }
    // All joints together; a joint over its budget steps its K_GE back. Each run is a
    // trial of the report.
    // Rounded as the preset will hold them, so that the report's runs are the preset's.
    let mut tuned: Vec<Gains> = tuner
        .joints
        .iter()
        .map(|g| Gains {
            mbar: round(g.mbar),
            wn: round(g.wn),
            zeta: round(g.zeta),
            k_ge: round(g.k_ge),
        })
        .collect();
    let mut together = None;
    for _ in 0..20 {
        let run = tuner.run("tdcge", &tuned)?;
        if let Some(f) = &run.failure {
            // Not a matter of one joint's K_GE: the tuned set is given up.
            for j in 0..axes {
                tuner.trials.push(Trial {
                    step: "all joints",
                    joint: j,
                    gains: tuned[j],
                    figures: Some(run.figures(j)),
                    verdict: format!("ended early: {f}"),
                });
            }
            break;
        }
        let mut over = Vec::new();
        for j in 0..axes {
            let f = run.figures(j);
            let verdict = if f.chattering_per_s > budget[j] {
                over.push(j);
                format!("chatters: {:.1} > {:.1} /s", f.chattering_per_s, budget[j])
            } else if f.noise_increments > noise_max {
                over.push(j);
                format!("noisy: {:.3} > {noise_max} increments", f.noise_increments)
            } else {
                "kept".to_owned()
            };
            tuner.trials.push(Trial {
                step: "all joints",
                joint: j,
                gains: tuned[j],
                figures: Some(f),
                verdict,
            });
        }
        if over.is_empty() {
            together = Some(run);
            break;
        }
        for j in over {
            tuned[j].k_ge = round(tuned[j].k_ge / std::f64::consts::SQRT_2);
        }
    }
    tuner.progress.finish();
    // The tuned set is kept only if every joint tracks at least as well as with the
    // preset's own gains (the joints move together: it is all or nothing).
    let improved = together.as_ref().is_some_and(|run| {
        (0..axes).all(|j| run.figures(j).max_abs_error <= start.figures(j).max_abs_error)
    });
    let preset_path = args.out.join("preset.toml");
    write_preset(
        &source,
        &args.base.set,
        improved.then_some(tuned.as_slice()),
        &preset_path,
    )?;
    // The written preset must load as it is; its run is the one the report shows.
    let written = Source::file(&preset_path).map_err(|e| e.to_string())?;
    let result_run = sim::load(&written, &[])
        .and_then(|p| sim::simulate(&p))
        .map_err(|e| format!("{}: the written preset: {e}", preset_path.display()))?;
    if let Some(run) = together.as_ref().filter(|_| improved) {
        for j in 0..axes {
            if result_run.figures(j) != run.figures(j) {
                return Err(format!(
                    "{}: the written preset does not run as tuned (joint {j})",
                    preset_path.display()
                ));
            }
        }
    }
    let result = gains_of(&result_run);
    report(
        args,
        &source.label,
        &start,
        &result_run,
        &result,
        improved,
        &budget,
        &tuner.trials,
    )?;
    eprintln!(
        "tune: {} trials; gains in {}, report in {}",
        tuner.trials.len(),
        preset_path.display(),
        args.out.join("report.md").display()
    );
    Ok(0)
}

/// The source preset with the `--set` overrides applied (as the controller applies
/// them) and, when given, the tuned law and gains.
fn write_preset(
    source: &Source,
    sets: &[String],
    tuned: Option<&[Gains]>,
    path: &Path,
) -> Result<(), String> {
    let table: toml::Table =
        toml::from_str(&source.text).map_err(|e| format!("{}: {e}", source.label))?;
    let mut root = toml::Value::Table(table);
    let mut all = sets.to_vec();
    if let Some(gains) = tuned {
        all.extend(self::sets("tdcge", gains));
    }
    for s in &all {
        config::apply_override(&mut root, s).map_err(|e| e.to_string())?;
    }
    let text = format!(
        "# {} by `tdcctl tune` (section 3.3) from {}; the trials are in report.md beside this file.\n\n{}",
        if tuned.is_some() {
            "Gains"
        } else {
            "The preset's own gains, kept"
        },
        source.label,
        toml::to_string(&root).map_err(|e| e.to_string())?
    );
    std::fs::write(path, text).map_err(|e| format!("{}: {e}", path.display()))
}

/// Four significant digits: what a person would type, and what the report's runs use.
fn round(v: f64) -> f64 {
    if v == 0.0 {
        return 0.0;
    }
    let p = 10f64.powi(3 - v.abs().log10().floor() as i32);
    (v * p).round() / p
}

#[allow(clippy::too_many_arguments)]
fn report(
    args: &Args,
    label: &str,
    start: &Run,
    tuned: &Run,
    gains: &[Gains],
    improved: bool,
    budget: &[f64],
    trials: &[Trial],
) -> Result<(), String> {
    let (unit, k) = controller::cycle::display_unit(&start.preset);
    let cmd = start.preset.drive.mode.unit();
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Tuning by section 3.3: {label}\n\nWritten by `tdcctl tune` (commit {}). Noise limit {} increments; \
         chattering budget per joint {} {cmd}/s ({}).\n",
        controller::COMMIT,
        args.noise_max,
        budget
            .iter()
            .map(|b| format!("{b:.1}"))
            .collect::<Vec<_>>()
            .join(" / "),
        if args.chatter_max.is_some() {
            "--chatter-max"
        } else {
            "what the preset's own gains chatter"
        }
    );
    let _ = writeln!(
        md,
        "{}\n\n| joint | gains | max abs error ({unit}) | mean abs error ({unit}) | chattering ({cmd}/s) | noise (increments) |\n|---|---|---|---|---|---|",
        if improved {
            "The tuned gains track at least as well as the preset's on every joint, within the budget:"
        } else {
            "The tuned gains did not beat the preset's on every joint: the preset's are kept."
        }
    );
    let start_gains = gains_of(start);
    for j in 0..start.preset.axes() {
        for (what, run, g) in [
            ("preset", start, start_gains[j]),
            ("tuned", tuned, gains[j]),
        ] {
            let f = run.figures(j);
            let _ = writeln!(
                md,
                "| {} | {what}: M̄ {}, ω_n {}, ζ {}, K_GE {} | {:.5} | {:.6} | {:.1} | {:.3} |",
                start.preset.drive.axis[j].name(),
                round(g.mbar),
                round(g.wn),
                round(g.zeta),
                round(g.k_ge),
                f.max_abs_error * k,
                f.mean_abs_error * k,
                f.chattering_per_s,
                f.noise_increments
            );
        }
    }
    let _ = writeln!(
        md,
        "\n## Every trial\n\n| step | joint | M̄ | K_GE | ω_n | max abs error ({unit}) | chattering ({cmd}/s) | noise | verdict |\n|---|---|---|---|---|---|---|---|---|"
    );
    let mut path: Vec<Vec<(f64, f64)>> = vec![Vec::new(); start.preset.axes()];
    for t in trials {
        let (e, c, n) = t.figures.map_or(("–".into(), "–".into(), "–".into()), |f| {
            (
                format!("{:.5}", f.max_abs_error * k),
                format!("{:.1}", f.chattering_per_s),
                format!("{:.3}", f.noise_increments),
            )
        });
        if let Some(f) = t.figures
            && t.verdict == "kept"
        {
            path[t.joint].push((f.chattering_per_s, f.max_abs_error * k));
        }
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {e} | {c} | {n} | {} |",
            t.step,
            start.preset.drive.axis[t.joint].name(),
            round(t.gains.mbar),
            round(t.gains.k_ge),
            round(t.gains.wn),
            t.verdict
        );
    }
    let series: Vec<Series> = path
        .into_iter()
        .enumerate()
        .filter(|(_, p)| !p.is_empty())
        .map(|(j, p)| {
            Series::line(
                format!("{}: kept trials", start.preset.drive.axis[j].name()),
                p,
                j,
            )
        })
        .collect();
    if !series.is_empty() {
        figure::xy(
            &args.out.join("tune.svg"),
            "Tuning: maximum error against chattering, the kept trials in order",
            &format!("chattering ({cmd}/s)"),
            &format!("max abs error ({unit})"),
            &series,
        )?;
        let _ = writeln!(md, "\n![the kept trials](tune.svg)");
    }
    let path = args.out.join("report.md");
    std::fs::write(&path, md).map_err(|e| format!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tuning_the_1dof_arm_tracks_better_than_its_preset_without_more_chattering() {
        let dir = std::env::temp_dir().join(format!("tdc-tune-test-{}", std::process::id()));
        let args = Args {
            base: offline::Base {
                config: None,
                preset: "pendulum".into(),
                set: Vec::new(),
            },
            out: dir.clone(),
            noise_max: 0.5,
            chatter_max: None,
            natural_frequency: None,
        };
        assert_eq!(run(&args).unwrap(), 0);
        let source = Source::embedded("pendulum").unwrap();
        let before = sim::simulate(&sim::load(&source, &[]).unwrap()).unwrap();
        let written = Source::file(&dir.join("preset.toml")).unwrap();
        let after = sim::simulate(&sim::load(&written, &[]).unwrap()).unwrap();
        let (b, a) = (before.figures(0), after.figures(0));
        assert!(after.failure.is_none());
        assert!(a.max_abs_error < b.max_abs_error, "{a:?} against {b:?}");
        assert!(
            a.chattering_per_s <= b.chattering_per_s,
            "{a:?} against {b:?}"
        );
        let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
        assert!(report.contains("| 3: M̄ (TDC) |") && report.contains("| 4: K_GE (TDCGE) |"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_written_preset_applies_sets_as_the_controller_does() {
        let dir = std::env::temp_dir().join(format!("tdc-tune-sets-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("preset.toml");
        let source = Source::embedded("pendulum").unwrap();
        // The bracket form and a bare word, as --set takes them.
        let sets = vec![
            "controller.joint[0].mbar=0.5".to_owned(),
            "controller.law=tdc".to_owned(),
        ];
        write_preset(&source, &sets, None, &path).unwrap();
        let p = config::load(&Source::file(&path).unwrap(), &[]).unwrap();
        assert_eq!(p.controller.joint[0].mbar, 0.5);
        assert_eq!(p.controller.law, config::LawKind::Tdc);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
