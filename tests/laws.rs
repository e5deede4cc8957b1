//! Every law on every preset, in process and in lockstep: TDCNTSM tracks, TDCGS at a
//! preset's own gains leads TDCGE and keeps its lead through encoder noise, and the
//! watch on the time-delay estimate faults a diverged estimate by name while no preset
//! run trips it.

use config::{LawKind, Preset, Source};
use controller::NoClock;
use controller::envelope::Limit;
use controller::{Controller, RunError};

const PRESETS: [&str; 4] = ["pendulum", "jtm10", "faraman-at2", "ecat-motor"];

fn load(name: &str, sets: &[String]) -> Preset {
    let source = Source::embedded(name).expect("embedded preset");
    config::load(&source, sets).unwrap_or_else(|e| panic!("{e}"))
}

fn with_law(name: &str, law: LawKind, extra: &[&str]) -> Preset {
    let mut sets = vec![format!("controller.law=\"{law}\"")];
    sets.extend(extra.iter().map(|s| (*s).to_owned()));
    load(name, &sets)
}

/// A joint's figures from a run: largest error and chattering over the evaluated
/// part (the lab's measures: `TrackingStats`).
#[derive(Debug, Clone, Copy)]
struct Figures {
    max_abs_error: f64,
    chattering_per_s: f64,
}

/// The run's end (`None`: every cycle ran) and per joint its figures.
fn run(p: &Preset) -> (Option<RunError>, Vec<Figures>) {
    let mut ctl: Controller<_> = tdc_tests::in_process(p);
    let cycles = (p.controller.duration_s / p.controller.period_s).round() as usize;
    let mut end = None;
    for _ in 0..cycles {
        if let Err(e) = ctl.cycle(&NoClock) {
            end = Some(e);
            break;
        }
    }
    let stats = *ctl.stats();
    let figures = (0..p.axes())
        .map(|j| Figures {
            max_abs_error: stats.joint[j].max_abs_error,
            chattering_per_s: stats.chattering_per_s(j, p.controller.period_s),
        })
        .collect();
    (end, figures)
}

#[test]
fn every_law_runs_every_preset_to_its_end_without_tripping_the_tde_watch() {
    for name in PRESETS {
        for law in LawKind::ALL {
            if law == LawKind::Tdcsa && name == "faraman-at2" {
                continue; // the paper gives the arm no TDCSA gains
            }
            let p = with_law(name, law, &[]);
            let (end, figures) = run(&p);
            assert!(end.is_none(), "{name} under {law}: {}", end.unwrap());
            for (j, f) in figures.iter().enumerate() {
                // Tracking: every joint well inside its following-error bound.
                let bound = p.controller.envelope[j].following_error_max;
                assert!(
                    f.max_abs_error < 0.2 * bound,
                    "{name} under {law}, joint {j}: {f:?} against {bound}"
                );
            }
        }
    }
}

#[test]
fn tdcntsm_tracks_every_preset_at_least_as_well_as_tdc_at_no_more_chattering() {
    // The literature baseline at the presets' gains (chosen by the rule of the presets'
    // comments, the PD's stiffness inside the boundary layer): it must track, within
    // TDC's error (with a margin) and without more chattering than TDCGE's.
    for name in PRESETS {
        let runs: Vec<_> = [LawKind::Tdc, LawKind::Tdcge, LawKind::Tdcntsm]
            .into_iter()
            .map(|law| run(&with_law(name, law, &[])))
            .collect();
        assert!(runs.iter().all(|(end, _)| end.is_none()), "{name}");
        for j in 0..runs[0].1.len() {
            let (tdc, ge, ntsm) = (runs[0].1[j], runs[1].1[j], runs[2].1[j]);
            eprintln!("{name} joint {j}: TDC {tdc:?}, TDCGE {ge:?}, TDCNTSM {ntsm:?}");
            assert!(
                ntsm.max_abs_error < 1.25 * tdc.max_abs_error,
                "{name} joint {j}: TDCNTSM {ntsm:?} against TDC {tdc:?}"
            );
            assert!(
                ntsm.chattering_per_s < 1.05 * ge.chattering_per_s,
                "{name} joint {j}: TDCNTSM {ntsm:?} against TDCGE {ge:?}"
            );
        }
    }
}

/// TDCGS's largest error over TDCGE's, and its chattering over TDCGE's, per joint.
fn tdcgs_against_tdcge(name: &str, extra: &[&str]) -> Vec<(f64, f64)> {
    let (e0, ge) = run(&with_law(name, LawKind::Tdcge, extra));
    let (e1, gs) = run(&with_law(name, LawKind::Tdcgs, extra));
    assert!(e0.is_none() && e1.is_none(), "{name} {extra:?}");
    ge.iter()
        .zip(&gs)
        .map(|(a, b)| {
            (
                b.max_abs_error / a.max_abs_error,
                b.chattering_per_s / a.chattering_per_s,
            )
        })
        .collect()
}

#[test]
fn tdcgs_at_each_ideal_preset_s_own_gains_leads_tdcge_at_no_more_chattering() {
    for name in ["pendulum", "jtm10", "faraman-at2"] {
        for (j, (error, chattering)) in tdcgs_against_tdcge(name, &[]).into_iter().enumerate() {
            eprintln!("{name} joint {j}: TDCGS/TDCGE error {error:.3}, chattering {chattering:.3}");
            assert!(error < 1.0, "{name} joint {j}: error ratio {error}");
            assert!(
                chattering <= 1.05,
                "{name} joint {j}: chattering ratio {chattering}"
            );
        }
    }
}

#[test]
fn tdcgs_leads_through_encoder_noise_to_half_a_count_rms_and_is_never_behind_to_one() {
    // The 1-DOF arm, its own gains, the encoder's noise before quantization.
    for noise in [0.0, 0.3, 0.5, 1.0] {
        let set = format!("plant.noise_counts={noise}");
        let r = tdcgs_against_tdcge("pendulum", &[&set]);
        let (error, chattering) = r[0];
        eprintln!(
            "noise {noise} count rms: TDCGS/TDCGE error {error:.3}, chattering {chattering:.3}"
        );
        // Ahead while the noise leaves the stick visible; never behind TDCGE: where the
        // detector cannot see the stick through the noise, TDCGS is TDCGE.
        if noise <= 0.5 {
            assert!(error < 0.9, "noise {noise}: error ratio {error}");
        }
        assert!(error <= 1.0 + 1e-9, "noise {noise}: error ratio {error}");
        assert!(
            chattering <= 1.05,
            "noise {noise}: chattering ratio {chattering}"
        );
    }
}

/// Runs `p` until it ends; the trip that ended it and the cycle it came in.
fn trip_of(p: &Preset) -> (controller::envelope::Trip, u64) {
    let mut ctl = tdc_tests::in_process(p);
    let cycles = (p.controller.duration_s / p.controller.period_s).round() as u64;
    for k in 0..cycles {
        match ctl.cycle(&NoClock) {
            // No other trip first (a following error's would begin a controlled stop).
            Ok(_) => assert!(ctl.trip().is_none(), "{}: {:?} first", p.name(), ctl.trip()),
            Err(RunError::Trip { trip, .. }) => return (trip, k),
            Err(e) => panic!("{}: ended by {e}, not by a trip", p.name()),
        }
    }
    panic!("{}: ran to its end", p.name());
}

#[test]
fn an_mbar_far_above_the_bound_faults_by_name_within_a_second() {
    // Validation refuses these M̄ (see config's tests); the validated preset is `Copy`
    // and its fields public, so a test hands the controller what a hand-built parameter
    // set could.
    let cases: [(&str, &[f64]); 3] = [
        ("pendulum", &[5.0]),
        ("faraman-at2", &[3.1, 2.4, 1.92]),
        ("ecat-motor", &[0.05]),
    ];
    for (name, mbar) in cases {
        for law in [LawKind::Tdc, LawKind::Tdcge, LawKind::Tdcntsm] {
            let mut p = with_law(name, law, &[]);
            for (j, m) in mbar.iter().enumerate() {
                p.controller.joint[j].mbar = *m;
                p.controller.joint[j].mbar_stick = *m;
            }
            let (trip, k) = trip_of(&p);
            let t = k as f64 * p.controller.period_s;
            eprintln!("{name} under {law}: {trip} at {t:.3} s");
            assert_eq!(
                trip.limit,
                Limit::TdeDivergence,
                "{name} under {law}: {trip}"
            );
            assert!(trip.limit.name().contains("tde_divergence"));
            assert!(t < 1.0, "{name} under {law}: only at {t} s");
        }
    }
}
