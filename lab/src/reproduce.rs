//! `tdcctl reproduce`: every experiment of the paper on the simulator, into a report
//! folder (`report.md` with SVG figures; every table generated from the runs).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::analysis;
use crate::sim::{self, Run};
use controller::cycle::display_unit;

use crate::figure::{self, Panel, Series};
use crate::offline::{self, Progress};

/// The paper's published figures, for the columns beside ours.
mod paper {
    /// Table 2, maximum tracking error of the JTM10, mm: TDC, TDCSA, TDCGE.
    pub const TABLE2_MM: [f64; 3] = [0.60, 0.045, 0.048];
    /// Table 3, maximum tracking error per joint of the Faraman-AT2, deg: TDC, TDCGE.
    pub const TABLE3_DEG: [[f64; 2]; 3] = [[0.0182, 0.0033], [0.0313, 0.0111], [0.0556, 0.0197]];
    /// Table 4, mean deviation of the tracking error, deg: TDC, TDCGE.
    pub const TABLE4_DEG: [[f64; 2]; 3] = [[0.0025, 0.0010], [0.0078, 0.0018], [0.0103, 0.0023]];
}

/// One run of the report: its label and its `--set` overrides on the preset.
struct Case {
    preset: &'static str,
    label: &'static str,
    sets: &'static [&'static str],
}

const CASES: [Case; 13] = [
    Case {
        preset: "pendulum",
        label: "TDC",
        sets: &["controller.law=\"tdc\""],
    },
    Case {
        preset: "pendulum",
        label: "TDCGE, K_GE = 50",
        sets: &[
            "controller.law=\"tdcge\"",
            "controller.joint.0.k_ge_per_s=50",
        ],
    },
    Case {
        preset: "pendulum",
        label: "TDCGE, K_GE = 100",
        sets: &[
            "controller.law=\"tdcge\"",
            "controller.joint.0.k_ge_per_s=100",
        ],
    },
    Case {
        preset: "jtm10",
        label: "TDC",
        sets: &["controller.law=\"tdc\""],
    },
    Case {
        preset: "jtm10",
        label: "TDCSA",
        sets: &["controller.law=\"tdcsa\""],
    },
    Case {
        preset: "jtm10",
        label: "TDCGE",
        sets: &["controller.law=\"tdcge\""],
    },
    Case {
        preset: "faraman-at2",
        label: "TDC",
        sets: &["controller.law=\"tdc\""],
    },
    Case {
        preset: "faraman-at2",
        label: "TDCGE",
        sets: &["controller.law=\"tdcge\""],
    },
    Case {
        preset: "jtm10-hw",
        label: "TDC",
        sets: &["controller.law=\"tdc\""],
    },
    Case {
        preset: "jtm10-hw",
        label: "TDCSA",
        sets: &["controller.law=\"tdcsa\""],
    },
    Case {
        preset: "jtm10-hw",
        label: "TDCGE",
        sets: &["controller.law=\"tdcge\""],
    },
    Case {
        preset: "faraman-at2-hw",
        label: "TDC",
        sets: &["controller.law=\"tdc\""],
    },
    Case {
        preset: "faraman-at2-hw",
        label: "TDCGE",
        sets: &["controller.law=\"tdcge\""],
    },
];

/// The command's total variation per second over a sliding window of `w` cycles.
fn moving_chatter(u: &[f64], w: usize, period_s: f64) -> Vec<f64> {
    let mut out = Vec::with_capacity(u.len());
    let d: Vec<f64> = std::iter::once(0.0)
        .chain(u.windows(2).map(|p| (p[1] - p[0]).abs()))
        .collect();
    let mut sum = 0.0;
    for k in 0..d.len() {
        sum += d[k];
        if k >= w {
            sum -= d[k - w];
        }
        out.push(sum / (w.min(k + 1) as f64 * period_s));
    }
    out
}

fn times(run: &Run) -> Vec<f64> {
    run.series(|r| r.t_s)
}

fn trace(run: &Run, scale: f64, f: impl Fn(&controller::CycleRecord) -> f64) -> Vec<(f64, f64)> {
    times(run)
        .into_iter()
        .zip(run.series(|r| f(r) * scale))
        .collect()
}

/// The segment length of the spectra: a power of two of at most the evaluated cycles.
fn segment(run: &Run) -> usize {
    let n = run.evaluated().len().saturating_sub(1);
    1 << (usize::BITS - 1 - n.max(16).leading_zeros())
}

pub fn run(out: &Path, jobs: Option<usize>) -> Result<u8, String> {
    offline::watch_interrupt();
    std::fs::create_dir_all(out)
        .map_err(|e| format!("--out {}: cannot create the folder: {e}", out.display()))?;
    let mut presets = Vec::new();
    for c in &CASES {
        let source = config::Source::embedded(c.preset).ok_or("no such preset")?;
        let sets: Vec<String> = c.sets.iter().map(|s| (*s).to_owned()).collect();
        presets.push(sim::load(&source, &sets).map_err(|e| e.to_string())?);
    }
    // TDCGE's trade-off: each preset with its K_GE scaled on every joint.
    let mut tradeoff = Vec::new();
    for name in TRADEOFF_PRESETS {
        let source = config::Source::embedded(name).ok_or("no such preset")?;
        let base = sim::load(&source, &["controller.law=\"tdcge\"".to_owned()])
            .map_err(|e| e.to_string())?;
        // TDCGE, then TDCGS with M̄ doubled while the joint is stuck (within the
        // stability bound where the plant has one), each over the same K_GE.
        for law in ["tdcge", "tdcgs"] {
            for m in TRADEOFF_SCALES {
                let mut sets = vec![format!("controller.law=\"{law}\"")];
                for j in 0..base.axes() {
                    let k = (base.controller.joint[j].k_ge * m).min(0.9 / base.controller.period_s);
                    sets.push(format!("controller.joint.{j}.k_ge_per_s={k:?}"));
                    if law == "tdcgs" {
                        let mut stick = 2.0 * base.controller.joint[j].mbar;
                        if let Some(bound) = base.plant.model.command_inertia() {
                            stick = stick.min(0.95 * 2.0 * bound);
                        }
                        sets.push(format!("controller.joint.{j}.mbar_stick={stick:?}"));
                    }
                }
                tradeoff.push(sim::load(&source, &sets).map_err(|e| e.to_string())?);
            }
        }
    }
    let cases = presets.len();
    presets.extend(tradeoff);
    let mut progress = Progress::new("reproduce", presets.len() as u64);
    let runs = offline::parallel(&presets, offline::jobs(jobs), &mut progress, sim::simulate);
    progress.finish();
    let runs: Vec<Run> = runs
        .into_iter()
        .collect::<Result<_, _>>()
        .map_err(|e: sim::LabError| e.to_string())?;
    let (runs, tradeoff) = runs.split_at(cases);
    for (c, r) in CASES.iter().zip(runs) {
        if let Some(f) = &r.failure {
            return Err(format!(
                "{} / {}: the run ended early: {f}",
                c.preset, c.label
            ));
        }
    }
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# The paper, reproduced on the simulator\n\nWritten by `tdcctl reproduce` (commit {}). \
         Every number below comes from the runs of this report; the paper's columns are its \
         published values. Lockstep, in-process, each preset's full duration, errors from its \
         `evaluate_from_s`. Chattering is the command's total variation per second over the \
         same window (`lab::analysis::chattering_per_s`).\n",
        controller::COMMIT
    );
    section_1dof(out, &runs[0..3], &mut md)?;
    section_jtm10(out, &runs[3..6], &mut md)?;
    section_faraman(out, &runs[6..8], &mut md)?;
    section_tradeoff(out, tradeoff, &mut md)?;
    section_hw(out, &runs[3..8], &runs[8..13], &mut md)?;
    let path = out.join("report.md");
    std::fs::write(&path, md).map_err(|e| format!("{}: {e}", path.display()))?;
    eprintln!(
        "reproduce: {} runs, report in {}",
        runs.len() + tradeoff.len(),
        path.display()
    );
    Ok(0)
}

fn svg(out: &Path, name: &str) -> PathBuf {
    out.join(name)
}

fn chatter_panel(runs: &[Run], labels: &[&str], joint: usize, unit: &str) -> Panel {
    Panel {
        y_label: format!("chattering ({unit}/s, 0.1 s window)"),
        series: runs
            .iter()
            .zip(labels)
            .enumerate()
            .map(|(n, (r, l))| {
                let l_s = r.preset.controller.period_s;
                let u = r.series(|c| c.command[joint]);
                let total = analysis::chattering_per_s(&u, l_s);
                let w = (0.1 / l_s).round() as usize;
                Series::line(
                    format!("{l}: {total:.0} {unit}/s over the run"),
                    // From the first full window on.
                    times(r)
                        .into_iter()
                        .zip(moving_chatter(&u, w, l_s))
                        .skip(w)
                        .collect(),
                    n,
                )
            })
            .collect(),
    }
}

/// The reference of the first run, then one panel of tracking error per run (joint 0).
fn error_panels(runs: &[Run], labels: &[&str], unit: &str, k: f64, suffix: &str) -> Vec<Panel> {
    let mut panels = vec![Panel {
        y_label: format!("θd ({unit})"),
        series: vec![Series::line(
            "reference",
            trace(&runs[0], k, |c| c.reference[0]),
            4,
        )],
    }];
    for (n, (r, l)) in runs.iter().zip(labels).enumerate() {
        panels.push(Panel {
            y_label: format!("e ({unit})"),
            series: vec![Series::line(
                format!("{l}{suffix}"),
                trace(r, k, |c| c.error[0]),
                n,
            )],
        });
    }
    panels
}

fn section_1dof(out: &Path, runs: &[Run], md: &mut String) -> Result<(), String> {
    let labels = ["TDC", "TDCGE, K_GE = 50", "TDCGE, K_GE = 100"];
    let (unit, k) = display_unit(&runs[0].preset);
    let cmd = runs[0].preset.drive.mode.unit();
    let _ = writeln!(
        md,
        "## Section 3.2: the 1-DOF arm\n\nM̄ = 1.0, K_D = 20, K_P = 100, L = 1 ms, θd = 10° sin(πt/2), Coulomb friction 5 N·m.\n\n\
         | law | max abs error ({unit}) | mean abs error ({unit}) | max error after the reversal (s) | chattering ({cmd}/s) |\n|---|---|---|---|---|"
    );
    for (r, l) in runs.iter().zip(labels) {
        let f = r.figures(0);
        let _ = writeln!(
            md,
            "| {l} | {:.4} | {:.5} | {:.3} | {:.0} |",
            f.max_abs_error * k,
            f.mean_abs_error * k,
            r.stats.joint[0].max_error_after_zero_velocity_s,
            f.chattering_per_s
        );
    }
    let panels = error_panels(runs, &labels, unit, k, "");
    figure::stacked(
        &svg(out, "1dof-errors.svg"),
        "1-DOF arm: reference and tracking error per law",
        "t (s)",
        &panels,
    )?;

    // Fig. 3: eq. (20) beside the response measured from each TDCGE run.
    let mut fig3 = Vec::new();
    let mut deviations = Vec::new();
    for (n, r) in runs[1..].iter().enumerate() {
        let k_ge = r.preset.controller.joint[0].k_ge;
        let omegas: Vec<f64> = (0..=120)
            .map(|i| 10f64.powf(-1.0 + 4.0 * i as f64 / 120.0))
            .collect();
        fig3.push(Series::line(
            format!("eq. (20), K_GE = {k_ge}"),
            omegas
                .iter()
                .map(|w| (*w, analysis::eq20(*w, k_ge)))
                .collect(),
            n + 1,
        ));
        let (m, _) = r.measured_eq20(0).map_err(|e| e.to_string())?;
        // Up to 200 rad/s, the bins where ε has its power (1 % of its peak there), as
        // the check compares; above, quantization noise fills every bin.
        let shown = |k: &usize| {
            let w = std::f64::consts::TAU * m.freq_hz[*k];
            w > 0.0 && w <= 200.0
        };
        let peak = (0..m.freq_hz.len())
            .filter(shown)
            .map(|k| m.input_psd[k])
            .fold(0.0, f64::max);
        fig3.push(Series {
            label: format!("measured, K_GE = {k_ge}"),
            points: (0..m.freq_hz.len())
                .filter(|k| shown(k) && m.input_psd[*k] >= 0.01 * peak)
                .map(|k| (std::f64::consts::TAU * m.freq_hz[k], m.magnitude[k]))
                .collect(),
            colour: n + 1,
            markers: true,
        });
        deviations.push((k_ge, r.eq20_check(0, 50.0).map_err(|e| e.to_string())?));
    }
    figure::loglog(
        &svg(out, "1dof-fig3.svg"),
        "Fig. 3: |ε̃/ε| of the gradient estimator, eq. (20) and measured",
        "ω (rad/s)",
        "|ε̃(jω)/ε(jω)|",
        &fig3,
    )?;

    // Fig. 6: the spectra of ε (TDC) and ε̃ (TDCGE).
    let seg = segment(&runs[0]).min(2048);
    let fs = 1.0 / runs[0].preset.controller.period_s;
    let spectrum = |x: &[f64]| {
        let s = analysis::psd(x, fs, seg);
        s.freq_hz.into_iter().zip(s.value).collect::<Vec<_>>()
    };
    let mut fig6 = vec![Series::line(
        "ε, TDC (eq. 12)",
        spectrum(&runs[0].error_dynamics(0)),
        0,
    )];
    for (n, r) in runs[1..].iter().enumerate() {
        let (_, tilde) = r.estimation_errors(0);
        fig6.push(Series::line(
            format!(
                "ε̃, TDCGE K_GE = {} (eq. 14)",
                r.preset.controller.joint[0].k_ge
            ),
            spectrum(&tilde),
            n + 1,
        ));
    }
    figure::loglog(
        &svg(out, "1dof-fig6.svg"),
        "Fig. 6: power spectra of the TDE error ε and of ε̃",
        "f (Hz)",
        "PSD ((rad/s²)²/Hz)",
        &fig6,
    )?;

    let mut chatter = Vec::new();
    for (n, (r, l)) in runs.iter().zip(labels).enumerate() {
        chatter.push(Panel {
            y_label: format!("u ({cmd})"),
            series: vec![Series::line(l, trace(r, 1.0, |c| c.command[0]), n)],
        });
    }
    chatter.push(chatter_panel(runs, &labels, 0, cmd));
    figure::stacked(
        &svg(out, "1dof-chatter.svg"),
        "1-DOF arm: the command per law and its chattering",
        "t (s)",
        &chatter,
    )?;

    let _ = writeln!(
        md,
        "\n![1-DOF arm: errors](1dof-errors.svg)\n\n### Fig. 3: the gradient estimator as a high-pass (eq. 20)\n\n\
         Measured from each TDCGE run as the H1 estimate from ε to ε̃ (segments of one period of the trajectory, unwindowed, 50 % overlap), with \
         ε̃ = −ṡ (eq. 14 with the law's own sliding variable s = ė + K_D·e + K_P·∫e) and ε = ε̂ − ε̃. \
         The relation holds by construction of the estimator; what the measurement checks is the discrete \
         estimator against the continuous eq. (20).\n"
    );
    for (k_ge, c) in &deviations {
        let _ = writeln!(
            md,
            "- K_GE = {k_ge}: within {:.2} % of eq. (20) at the {} of {} bins up to ω = 50 rad/s where ε has \
             at least 1 % of its largest density there, the trajectory's harmonics ({}-cycle segments, one period of the trajectory each, unwindowed: bins every {:.2} rad/s).",
            c.worst * 100.0,
            c.bins,
            c.of,
            c.seg,
            2.0 * std::f64::consts::PI * fs / c.seg as f64
        );
    }
    let _ = writeln!(
        md,
        "\n![Fig. 3](1dof-fig3.svg)\n\n### Fig. 6: the TDE error and what the estimator leaves of it\n\n\
         ε = ë + K_D·ė + K_P·e under TDC (eq. 12) and ε̃ = −(ë + K_D·ė + K_P·e) under TDCGE (eq. 14), \
         both from the law's sliding variable; Welch, {seg}-cycle segments. The gradient estimator removes \
         the low-frequency part, more with the larger K_GE; above K_GE both lines meet.\n\n\
         ![Fig. 6](1dof-fig6.svg)\n\n![1-DOF arm: command and chattering](1dof-chatter.svg)\n"
    );
    Ok(())
}

fn section_jtm10(out: &Path, runs: &[Run], md: &mut String) -> Result<(), String> {
    let labels = ["TDC", "TDCSA", "TDCGE"];
    let (unit, k) = display_unit(&runs[0].preset);
    let cmd = runs[0].preset.drive.mode.unit();
    let _ = writeln!(
        md,
        "## Section 4.1: the JTM10 linear motor\n\nTable 2, beside the paper's column (gains: `config/presets/jtm10.toml`).\n\n\
         | law | max abs error ({unit}) | paper, Table 2 ({unit}) | mean abs error ({unit}) | chattering ({cmd}/s) |\n|---|---|---|---|---|"
    );
    for ((r, l), p) in runs.iter().zip(labels).zip(paper::TABLE2_MM) {
        let f = r.figures(0);
        let _ = writeln!(
            md,
            "| {l} | {:.3} | ±{p} | {:.4} | {:.0} |",
            f.max_abs_error * k,
            f.mean_abs_error * k,
            f.chattering_per_s
        );
    }
    let mut panels = error_panels(runs, &labels, unit, k, ": error");
    for (n, (r, l)) in runs.iter().zip(labels).enumerate() {
        panels.push(Panel {
            y_label: format!("u ({cmd})"),
            series: vec![Series::line(
                format!("{l}: command"),
                trace(r, 1.0, |c| c.command[0]),
                n,
            )],
        });
    }
    figure::stacked(
        &svg(out, "jtm10.svg"),
        "JTM10 (Fig. 8): reference, then error and command per law, each on its own scale",
        "t (s)",
        &panels,
    )?;
    figure::stacked(
        &svg(out, "jtm10-chatter.svg"),
        "JTM10: chattering of the command",
        "t (s)",
        &[chatter_panel(runs, &labels, 0, cmd)],
    )?;
    let _ = writeln!(
        md,
        "\n![JTM10](jtm10.svg)\n\n![JTM10 chattering](jtm10-chatter.svg)\n"
    );
    Ok(())
}

fn section_faraman(out: &Path, runs: &[Run], md: &mut String) -> Result<(), String> {
    let labels = ["TDC", "TDCGE"];
    let (unit, k) = display_unit(&runs[0].preset);
    let cmd = runs[0].preset.drive.mode.unit();
    let axes = runs[0].preset.axes();
    for (title, pick, table) in [
        ("Table 3, maximum tracking error", 0, paper::TABLE3_DEG),
        (
            "Table 4, mean deviation of the tracking error",
            1,
            paper::TABLE4_DEG,
        ),
    ] {
        let _ = writeln!(
            md,
            "{}\n\n| joint | (1) TDC | (2) TDCGE | (2)/(1) | paper (1) TDC | paper (2) TDCGE | paper (2)/(1) |\n|---|---|---|---|---|---|---|",
            if pick == 0 {
                format!("## Section 4.2: the 3-DOF arm (Faraman-AT2 stand-in)\n\n{title} ({unit}):")
            } else {
                format!("\n{title} ({unit}):")
            }
        );
        for j in 0..axes {
            let v = |r: &Run| {
                let f = r.figures(j);
                if pick == 0 {
                    f.max_abs_error * k
                } else {
                    f.mean_abs_error * k
                }
            };
            let (a, b) = (v(&runs[0]), v(&runs[1]));
            let [pa, pb] = table[j];
            let _ = writeln!(
                md,
                "| {} | {a:.4} | {b:.4} | {:.1} % | {pa} | {pb} | {:.1} % |",
                runs[0].preset.drive.axis[j].name(),
                100.0 * b / a,
                100.0 * pb / pa
            );
        }
    }
    let _ = writeln!(
        md,
        "\nChattering ({cmd}/s):\n\n| joint | TDC | TDCGE |\n|---|---|---|"
    );
    for j in 0..axes {
        let _ = writeln!(
            md,
            "| {} | {:.1} | {:.1} |",
            runs[0].preset.drive.axis[j].name(),
            runs[0].figures(j).chattering_per_s,
            runs[1].figures(j).chattering_per_s
        );
    }
    for (r, l) in runs.iter().zip(labels) {
        let mut panels = Vec::new();
        for j in 0..axes {
            let name = r.preset.drive.axis[j].name();
            panels.push(Panel {
                y_label: format!("{name} e ({unit})"),
                series: vec![Series::line(
                    format!("{name}: error"),
                    trace(r, k, |c| c.error[j]),
                    j,
                )],
            });
            panels.push(Panel {
                y_label: format!("{name} τ ({cmd})"),
                series: vec![Series::line(
                    format!("{name}: torque"),
                    trace(r, 1.0, |c| c.command[j]),
                    j,
                )],
            });
        }
        let name = format!("faraman-{}.svg", l.to_lowercase());
        figure::stacked(
            &svg(out, &name),
            &format!("3-DOF arm (Fig. 10), {l}: error and torque per joint"),
            "t (s)",
            &panels,
        )?;
        let _ = writeln!(md, "\n![3-DOF arm, {l}]({name})");
    }
    let panels: Vec<Panel> = (0..axes)
        .map(|j| {
            let mut p = chatter_panel(runs, &labels, j, cmd);
            p.y_label = format!("{} ({cmd}/s)", runs[0].preset.drive.axis[j].name());
            p
        })
        .collect();
    figure::stacked(
        &svg(out, "faraman-chatter.svg"),
        "3-DOF arm: chattering of the command per joint (0.1 s window)",
        "t (s)",
        &panels,
    )?;
    let _ = writeln!(md, "\n![3-DOF arm chattering](faraman-chatter.svg)");
    Ok(())
}

/// The presets of the trade-off figure, and the factors on their K_GE.
const TRADEOFF_PRESETS: [&str; 3] = ["pendulum", "jtm10", "faraman-at2"];
const TRADEOFF_SCALES: [f64; 6] = [0.25, 0.5, 1.0, 2.0, 4.0, 8.0];

fn section_tradeoff(out: &Path, runs: &[Run], md: &mut String) -> Result<(), String> {
    let _ = writeln!(
        md,
        "\n## Error against chattering as K_GE rises: TDCGE and TDCGS\n\n\
         Each preset at its own gains, with K_GE scaled by {} on every joint (at most 0.9/L), \
         under TDCGE and under TDCGS with `mbar_stick` = 2·M̄ (at most 0.95 of the stability \
         bound 2·M where the plant has one). A higher K_GE buys less error with more \
         chattering; where TDCGS's line lies below TDCGE's, it tracks better at equal chattering.\n",
        TRADEOFF_SCALES.map(|m| format!("{m}")).join(", ")
    );
    let per = TRADEOFF_SCALES.len();
    for (n, name) in TRADEOFF_PRESETS.iter().enumerate() {
        let set = &runs[2 * n * per..2 * (n + 1) * per];
        if let Some((r, f)) = set.iter().find_map(|r| r.failure.as_ref().map(|f| (r, f))) {
            return Err(format!(
                "{name}, {} K_GE {:?}: the run ended early: {f}",
                r.preset.controller.law.name(),
                r.preset.controller.joint[0].k_ge
            ));
        }
        let (unit, k) = display_unit(&set[0].preset);
        let cmd = set[0].preset.drive.mode.unit();
        let axes = set[0].preset.axes();
        let _ = writeln!(
            md,
            "\n{name}:\n\n| joint | law | K_GE (1/s) | max abs error ({unit}) | mean abs error ({unit}) | chattering ({cmd}/s) |\n|---|---|---|---|---|---|"
        );
        let mut series = Vec::new();
        for (l, runs) in set.chunks(per).enumerate() {
            let law = runs[0].preset.controller.law.name().to_uppercase();
            for j in 0..axes {
                let joint = set[0].preset.drive.axis[j].name();
                let mut points = Vec::new();
                let mut last = None;
                for r in runs {
                    // A factor the 0.9/L cap made equal to the one before is left out.
                    let k_ge = r.preset.controller.joint[j].k_ge;
                    if last == Some(k_ge) {
                        continue;
                    }
                    last = Some(k_ge);
                    let f = r.figures(j);
                    points.push((f.chattering_per_s, f.max_abs_error * k));
                    let _ = writeln!(
                        md,
                        "| {joint} | {law} | {k_ge} | {:.5} | {:.6} | {:.1} |",
                        f.max_abs_error * k,
                        f.mean_abs_error * k,
                        f.chattering_per_s
                    );
                }
                series.push(Series::line(format!("{joint}: {law}"), points, j + 3 * l));
            }
        }
        let file = format!("tradeoff-{name}.svg");
        figure::xy(
            &svg(out, &file),
            &format!("{name}: maximum error against chattering as K_GE rises"),
            &format!("chattering ({cmd}/s)"),
            &format!("max abs error ({unit})"),
            &series,
        )?;
        let _ = writeln!(md, "\n![{name}: error against chattering]({file})");
    }
    Ok(())
}

/// The -hw presets beside the ideal ones and the paper: every figure of Tables 2, 3 and
/// 4, and the -hw error traces beside the ideal ones. `ideal` and `hw` hold the JTM10's
/// TDC, TDCSA, TDCGE and the arm's TDC, TDCGE.
fn section_hw(out: &Path, ideal: &[Run], hw: &[Run], md: &mut String) -> Result<(), String> {
    let _ = writeln!(
        md,
        "\n## The -hw presets: the same gains on the hardware's departures from the ideal\n\n\
         `jtm10-hw` and `faraman-at2-hw` (their comments justify each value from a datasheet \
         figure and say which figures it moved) beside the ideal presets and the paper. \
         The band asked of each figure: 0.67-1.5× of the paper's.\n\n\
         | figure | ideal | -hw | paper | ideal/paper | -hw/paper |\n|---|---|---|---|---|---|"
    );
    let mut row = |name: String, a: f64, b: f64, p: f64| {
        let mark = |r: f64| {
            if (0.67..=1.5).contains(&r) {
                ""
            } else {
                " ✗"
            }
        };
        let (ra, rb) = (a / p, b / p);
        let _ = writeln!(
            md,
            "| {name} | {a:.4} | {b:.4} | {p} | {ra:.2}{} | {rb:.2}{} |",
            mark(ra),
            mark(rb)
        );
    };
    let (_, mm) = display_unit(&ideal[0].preset);
    for (n, law) in ["TDC", "TDCSA", "TDCGE"].iter().enumerate() {
        let v = |r: &Run| r.figures(0).max_abs_error * mm;
        row(
            format!("Table 2, {law}, max (mm)"),
            v(&ideal[n]),
            v(&hw[n]),
            paper::TABLE2_MM[n],
        );
    }
    let (_, deg) = display_unit(&ideal[3].preset);
    for (t, title) in [(0, "Table 3"), (1, "Table 4")] {
        for (n, law) in ["TDC", "TDCGE"].iter().enumerate() {
            for j in 0..ideal[3].preset.axes() {
                let v = |r: &Run| {
                    let f = r.figures(j);
                    deg * if t == 0 {
                        f.max_abs_error
                    } else {
                        f.mean_abs_error
                    }
                };
                let p = if t == 0 {
                    paper::TABLE3_DEG[j][n]
                } else {
                    paper::TABLE4_DEG[j][n]
                };
                row(
                    format!(
                        "{title}, {law}, {} {} (deg)",
                        ideal[3].preset.drive.axis[j].name(),
                        if t == 0 { "max" } else { "mean" }
                    ),
                    v(&ideal[3 + n]),
                    v(&hw[3 + n]),
                    p,
                );
            }
        }
    }
    // The error traces, ideal and -hw on one panel per law and joint.
    let both = |r: &Run, h: &Run, label: &str, j: usize, k: f64| Panel {
        y_label: format!("{label} e"),
        series: vec![
            Series::line(format!("{label}: ideal"), trace(r, k, |c| c.error[j]), 0),
            Series::line(format!("{label}: -hw"), trace(h, k, |c| c.error[j]), 1),
        ],
    };
    let panels: Vec<Panel> = ["TDC", "TDCSA", "TDCGE"]
        .iter()
        .enumerate()
        .map(|(n, l)| both(&ideal[n], &hw[n], l, 0, mm))
        .collect();
    figure::stacked(
        &svg(out, "jtm10-hw.svg"),
        "JTM10: error (mm) per law, ideal and -hw",
        "t (s)",
        &panels,
    )?;
    let mut panels = Vec::new();
    for (n, l) in ["TDC", "TDCGE"].iter().enumerate() {
        for j in 0..ideal[3].preset.axes() {
            let name = format!("{l} {}", ideal[3].preset.drive.axis[j].name());
            panels.push(both(&ideal[3 + n], &hw[3 + n], &name, j, deg));
        }
    }
    figure::stacked(
        &svg(out, "faraman-hw.svg"),
        "3-DOF arm: error (deg) per law and joint, ideal and -hw",
        "t (s)",
        &panels,
    )?;
    let _ = writeln!(
        md,
        "\n![JTM10, ideal and -hw](jtm10-hw.svg)\n\n![3-DOF arm, ideal and -hw](faraman-hw.svg)"
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_moving_chatter_of_a_square_wave_is_twice_its_amplitude_per_period() {
        let u: Vec<f64> = (0..500)
            .map(|k| if k % 2 == 0 { 0.5 } else { -0.5 })
            .collect();
        let c = moving_chatter(&u, 100, 1e-3);
        assert!((c[400] - 1000.0).abs() < 1e-9);
    }
}
