//! The paper's 3-DOF experiment (section 4.2, eq. 32-34, Tables 3 and 4) on the
//! Faraman-AT2 stand-in, run in process exactly as `controller --preset faraman-at2`
//! runs it, and the TDC stability bound along the run.

use config::{Preset, Source};
use controller::cycle::{NoClock, TrackingStats};
use controller::trajectory::Trajectory;
use plant_sim::arm::ArmModel;

/// Table 3 (TDC column): the paper's largest errors per joint, degrees.
const TABLE_3_TDC_DEG: [f64; 3] = [0.0182, 0.0313, 0.0556];

fn preset(law: &str) -> Preset {
    let source = Source::embedded("faraman-at2").expect("embedded preset");
    config::load(&source, &[format!("controller.law=\"{law}\"")]).unwrap_or_else(|e| panic!("{e}"))
}

/// Runs the preset's full duration; returns the statistics and the measured positions.
fn run(p: &Preset) -> (TrackingStats, Vec<[f64; 3]>) {
    let mut ctl = tdc_tests::in_process(p);
    let cycles = (p.controller.duration_s / p.controller.period_s).round() as usize;
    let mut path = Vec::with_capacity(cycles);
    for _ in 0..cycles {
        ctl.cycle(&NoClock).expect("cycle");
        let q = ctl.position();
        path.push([q[0], q[1], q[2]]);
    }
    (*ctl.stats(), path)
}

#[test]
fn tdcge_lowers_the_largest_and_the_mean_error_on_every_joint() {
    let (tdc, _) = run(&preset("tdc"));
    let (ge, _) = run(&preset("tdcge"));
    for i in 0..3 {
        let (t_max, g_max) = (tdc.joint[i].max_abs_error, ge.joint[i].max_abs_error);
        let (t_mean, g_mean) = (tdc.mean_abs_error(i), ge.mean_abs_error(i));
        eprintln!(
            "joint {}: max {:.4}° → {:.4}° ({:.0} %), mean {:.5}° → {:.5}° ({:.0} %)",
            i + 1,
            t_max.to_degrees(),
            g_max.to_degrees(),
            100.0 * g_max / t_max,
            t_mean.to_degrees(),
            g_mean.to_degrees(),
            100.0 * g_mean / t_mean
        );
        // Tables 3 and 4: TDCGE's figures are 18 % to 40 % of TDC's. Ask for a clear
        // cut on each joint and each figure, not a marginal one.
        assert!(
            g_max < 0.6 * t_max,
            "joint {i}: max {g_max:e} vs TDC {t_max:e} rad"
        );
        assert!(
            g_mean < 0.6 * t_mean,
            "joint {i}: mean {g_mean:e} vs TDC {t_mean:e} rad"
        );
    }
}

#[test]
fn plain_tdc_errs_by_the_order_of_table_3() {
    // The friction of the preset was chosen for this (the paper does not publish the
    // robot's): within a factor of four of each joint's Table 3 figure.
    let (tdc, _) = run(&preset("tdc"));
    for (i, paper) in TABLE_3_TDC_DEG.iter().enumerate() {
        let ours = tdc.joint[i].max_abs_error.to_degrees();
        assert!(
            ours > paper / 4.0 && ours < paper * 4.0,
            "joint {}: {ours:.4}° vs the paper's {paper}°",
            i + 1
        );
    }
}

#[test]
fn the_tdc_stability_bound_holds_on_the_reference_and_on_the_measured_path() {
    // |1 − M̄_i/M_ii(θ)| < 1 with M_ii in the command's units (motor N·m per joint
    // rad/s²), at every reference point of eq. (32) and every measured position of a
    // TDCGE run.
    let p = preset("tdcge");
    let model = ArmModel::new(&p.plant.model).expect("rrr-arm");
    let trajectory = Trajectory::new(p.trajectory, 3);
    let cycles = (p.controller.duration_s / p.controller.period_s).round() as usize;
    let reference = (0..cycles).map(|k| {
        let r = trajectory.at(k as f64 * p.controller.period_s);
        [r.pos[0], r.pos[1], r.pos[2]]
    });
    let (_, measured) = run(&p);
    for (what, range) in [
        ("reference", model.command_inertia_range(reference)),
        ("measured", model.command_inertia_range(measured)),
    ] {
        for (i, (lo, hi)) in range.iter().enumerate() {
            let mbar = p.controller.joint[i].mbar;
            let worst = (1.0 - mbar / lo).abs().max((1.0 - mbar / hi).abs());
            assert!(
                worst < 1.0,
                "{what} path, joint {i}: M_ii in [{lo}, {hi}], M̄ = {mbar}, |1 − M̄/M| = {worst}"
            );
        }
    }
}

#[test]
fn the_commands_stay_inside_the_drive_limits_without_saturating() {
    // The drive's peak limits (3 × the continuous ratings) are never reached: the
    // laws run unsaturated, as the paper's torque plots (Fig. 10 g-i) show.
    for law in ["tdc", "tdcge"] {
        let p = preset(law);
        let (stats, _) = run(&p);
        for i in 0..3 {
            let peak = stats.joint[i].peak_command;
            let limit = p.drive.axis[i].command_limit;
            assert!(
                peak < limit,
                "{law}, joint {i}: {peak} N·m vs limit {limit}"
            );
        }
    }
}
