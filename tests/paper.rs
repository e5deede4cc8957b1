//! The paper's claims, reproduced on the simulator: each test fails if a law, the
//! plant or the friction model is wrong.

use hal::DriveDevice;
use plant_sim::SimPlant;
use tdc_tests::{max_error, preset, run_in_process};

#[test]
fn pendulum_tdcge_with_k_ge_50_and_100_each_cut_tdc_error_substantially() {
    let tdc = max_error("pendulum", &["controller.law=\"tdc\""]);
    for k in ["50.0", "100.0"] {
        let ge = max_error(
            "pendulum",
            &[
                "controller.law=\"tdcge\"",
                &format!("controller.joint.0.k_ge_per_s={k}"),
            ],
        );
        assert!(
            ge < 0.5 * tdc,
            "K_GE = {k}: TDCGE {ge:e} rad vs TDC {tdc:e} rad"
        );
    }
    // A larger K_GE cancels more of the TDE error (Fig. 6).
    let ge50 = max_error(
        "pendulum",
        &[
            "controller.law=\"tdcge\"",
            "controller.joint.0.k_ge_per_s=50.0",
        ],
    );
    let ge100 = max_error(
        "pendulum",
        &[
            "controller.law=\"tdcge\"",
            "controller.joint.0.k_ge_per_s=100.0",
        ],
    );
    assert!(ge100 < ge50, "{ge100:e} !< {ge50:e}");
}

#[test]
fn tdc_error_peaks_just_after_the_velocity_crosses_zero() {
    // Section 2.2: Coulomb friction switches when the joint reverses, the TDE is one
    // period late and wrong, and the error peaks shortly after each reversal.
    let p = preset("pendulum", &["controller.law=\"tdc\""]);
    let (stats, records) = run_in_process(&p);
    let after = stats.joint[0].max_error_after_zero_velocity_s;
    assert!(
        after > 0.0 && after < 0.25,
        "max error {after} s after the reversal"
    );
    // And at every reversal, not once by chance: θd = 10° sin(πt/2) reverses at
    // t = 1, 3, 5, 7 s; the error in the 300 ms after each is more than twice the
    // largest of the rest of its half period.
    for reversal in [1.0, 3.0, 5.0, 7.0] {
        let peak = |from: f64, to: f64| {
            records
                .iter()
                .filter(|r| r.t_s >= from && r.t_s < to)
                .map(|r| r.error[0].abs())
                .fold(0.0, f64::max)
        };
        let just_after = peak(reversal, reversal + 0.3);
        let rest = peak(reversal + 0.3, reversal + 2.0);
        assert!(
            just_after > 2.0 * rest,
            "t = {reversal}: {just_after:e} vs {rest:e}"
        );
    }
}

#[test]
fn jtm10_tdcsa_and_tdcge_cut_tdc_error_by_a_large_factor() {
    let tdc = max_error("jtm10", &["controller.law=\"tdc\""]);
    let sa = max_error("jtm10", &["controller.law=\"tdcsa\""]);
    let ge = max_error("jtm10", &["controller.law=\"tdcge\""]);
    // Table 2: 0.60 mm → 0.045 mm and 0.048 mm, about 13×. Ask for at least 5×.
    assert!(sa * 5.0 < tdc, "TDCSA {sa:e} m vs TDC {tdc:e} m");
    assert!(ge * 5.0 < tdc, "TDCGE {ge:e} m vs TDC {tdc:e} m");
    // And plain TDC errs by the order of Table 2's 0.6 mm (the friction was chosen so).
    assert!((0.3e-3..1.2e-3).contains(&tdc), "TDC {tdc:e} m");
}

#[test]
fn without_friction_and_with_the_true_inertia_the_error_follows_eq_4() {
    // M̄ = m·l² = 1, no friction: TDE cancels gravity, and the error obeys
    // ë + K_D ė + K_P e = 0. The arm starts at rest while θ̇d(0) = 10°·π/2 /s, so
    // e(0) = 0, ė(0) = θ̇d(0) and, critically damped with ω_n = 10,
    // e(t) = ė(0)·t·e^(−10 t).
    let p = preset(
        "pendulum",
        &[
            "controller.law=\"tdc\"",
            "plant.friction.0.coulomb=0.0",
            "plant.friction.0.stiction=0.0",
            "controller.duration_s=1.5",
        ],
    );
    let (_, records) = run_in_process(&p);
    let e_dot0 = 10f64.to_radians() * std::f64::consts::FRAC_PI_2;
    let peak = e_dot0 * 0.1 * (-1.0f64).exp();
    let mut worst = 0.0f64;
    for r in &records {
        let t = r.t_s;
        let designed = e_dot0 * t * (-10.0 * t).exp();
        worst = worst.max((r.error[0] - designed).abs());
    }
    // Within 3% of the transient's peak (one period of delay and the encoder's
    // 6.4 µrad quantization are the only departures).
    assert!(
        worst < 0.03 * peak,
        "worst deviation {worst:e} rad vs peak {peak:e} rad"
    );
    // The same check fails for a wrong law: here, a TDC whose K_P is off by 2×.
    let q = preset(
        "pendulum",
        &[
            "controller.law=\"tdc\"",
            "plant.friction.0.coulomb=0.0",
            "plant.friction.0.stiction=0.0",
            "controller.duration_s=1.5",
            "controller.joint.0.natural_frequency_rad_s=14.142135623730951",
            "controller.joint.0.damping_ratio=0.7071067811865476",
        ],
    );
    let (_, wrong) = run_in_process(&q);
    let off = wrong
        .iter()
        .map(|r| (r.error[0] - e_dot0 * r.t_s * (-10.0 * r.t_s).exp()).abs())
        .fold(0.0, f64::max);
    assert!(
        off > 0.1 * peak,
        "a different error dynamics must be told apart ({off:e})"
    );
}

#[test]
fn a_stuck_plant_really_sticks_under_stiction() {
    // The JTM10 with 3.5 N of stiction: 3.3 V gives K_T/R_i·3.3 = 3.47 N, below the
    // breakaway force, and must not move the mover by a single count in 2 s; 3.5 V
    // (3.68 N) must.
    let p = preset("jtm10", &[]);
    let counts = |volts: f64| {
        let mut plant = SimPlant::from_preset(&p).expect("plant");
        plant.configure(&p.drive_config()).expect("configure");
        let mut before = [0u32; 1];
        plant.read(&mut before, 0).expect("read");
        plant.write(&[volts], 0).expect("write");
        let mut after = [0u32; 1];
        plant.read(&mut after, 2_000_000_000).expect("read");
        after[0].wrapping_sub(before[0]) as i32
    };
    assert_eq!(counts(3.3), 0);
    assert_eq!(counts(-3.3), 0);
    assert!(counts(3.5) > 100);
    assert!(counts(-3.5) < -100);
}

#[test]
fn the_same_seed_gives_a_bit_identical_run() {
    let overrides = ["plant.noise_counts=0.7", "plant.seed=42"];
    let (_, a) = run_in_process(&preset("jtm10", &overrides));
    let (_, b) = run_in_process(&preset("jtm10", &overrides));
    assert!(a == b, "two runs with one seed differ");
    let (_, c) = run_in_process(&preset(
        "jtm10",
        &["plant.noise_counts=0.7", "plant.seed=43"],
    ));
    assert!(a != c, "the seed must matter when there is noise");
}

#[test]
fn regression_an_overrun_skip_does_not_kick_the_command() {
    // A real-time overrun skips periods: the reference jumps ahead, the drive holds the
    // last output through the gap, and the first sample after it is stale. Differencing
    // across that gap once drove the pendulum's command from −10 N·m to the 100 N·m
    // limit and back. Now the law holds its estimates until fresh samples exist.
    let p = preset("pendulum", &[]);
    let mut ctl = tdc_tests::in_process(&p);
    let mut before = 0.0f64;
    let mut after = 0.0f64;
    for k in 0..3000 {
        if k == 1764 {
            ctl.skip_periods(3);
        }
        let r = ctl.cycle(&controller::NoClock).expect("cycle");
        if (1500..1764).contains(&k) {
            before = before.max(r.command[0].abs());
        }
        if (1764..2000).contains(&k) {
            after = after.max(r.command[0].abs());
        }
    }
    assert!(
        after < 2.0 * before,
        "after the skip the command peaks at {after} N·m (before: {before})"
    );
}
