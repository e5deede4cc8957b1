//! The -hw presets against the paper's hardware figures: each preset loads, runs in
//! lockstep with each of the paper's laws on one calibration, and each figure of Tables
//! 2, 3 and 4 lands where the preset says: within 0.67-1.5× of the paper's, or (the
//! figures the model does not reach, named in `config/presets/faraman-at2-hw.toml`)
//! below that band. A figure that moves in or out of the band fails the test, so the
//! preset's claim stays true.

use tdc_tests::{preset, run_in_process};

/// Where a figure lands against the paper's.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Lands {
    /// Within 0.67-1.5× of the paper's.
    Within,
    /// Below 0.67× (not reached with datasheet values; the preset says why).
    Below,
    /// Above 1.5×.
    Above,
}

fn lands(ratio: f64) -> Lands {
    if ratio < 0.67 {
        Lands::Below
    } else if ratio > 1.5 {
        Lands::Above
    } else {
        Lands::Within
    }
}

/// Runs `name` with `law`; per joint (max |e|, mean |e|) in the display unit.
fn figures(name: &str, law: &str) -> Vec<(f64, f64)> {
    let p = preset(name, &[&format!("controller.law=\"{law}\"")]);
    let (stats, records) = run_in_process(&p);
    let cycles = (p.controller.duration_s / p.controller.period_s).round() as usize;
    assert_eq!(records.len(), cycles, "{name}/{law}: the run ended early");
    assert_eq!(stats.cycles_run as usize, cycles);
    (0..p.axes())
        .map(|i| {
            let (_, scale) = p.drive.axis[i].kind.display();
            (
                stats.joint[i].max_abs_error * scale,
                stats.mean_abs_error(i) * scale,
            )
        })
        .collect()
}

#[test]
fn jtm10_hw_lands_within_the_band_of_table_2_with_every_law() {
    // Table 2, maximum tracking error, mm.
    let mut report = String::new();
    let mut all = Vec::new();
    for (law, paper) in [("tdc", 0.60), ("tdcsa", 0.045), ("tdcge", 0.048)] {
        let ours = figures("jtm10-hw", law)[0].0;
        let ratio = ours / paper;
        report += &format!("{law}: {ours:.4} mm against {paper} mm, {ratio:.2}×\n");
        all.push((law, ratio));
    }
    eprint!("{report}");
    for (law, ratio) in all {
        assert_eq!(lands(ratio), Lands::Within, "{law}: {ratio:.2}×\n{report}");
    }
}

#[test]
fn faraman_at2_hw_lands_where_its_preset_says_on_tables_3_and_4() {
    // Table 3 (max) and Table 4 (mean), deg, per joint: TDC then TDCGE; and where the
    // preset says each lands.
    use Lands::{Above, Below, Within};
    let paper = [
        (
            "tdc",
            [(0.0182, 0.0025), (0.0313, 0.0078), (0.0556, 0.0103)],
        ),
        (
            "tdcge",
            [(0.0033, 0.0010), (0.0111, 0.0018), (0.0197, 0.0023)],
        ),
    ];
    let expected = [
        [(Within, Within), (Within, Below), (Below, Below)],
        [(Above, Below), (Within, Below), (Below, Below)],
    ];
    let mut report = String::new();
    let mut got = [[(Within, Within); 3]; 2];
    for (l, (law, table)) in paper.iter().enumerate() {
        let ours = figures("faraman-at2-hw", law);
        for (j, ((max, mean), (pmax, pmean))) in ours.iter().zip(table).enumerate() {
            let (rmax, rmean) = (max / pmax, mean / pmean);
            report += &format!(
                "{law} joint {j}: max {max:.4}° ({rmax:.2}×), mean {mean:.4}° ({rmean:.2}×)\n"
            );
            got[l][j] = (lands(rmax), lands(rmean));
        }
    }
    eprint!("{report}");
    assert_eq!(got, expected, "\n{report}");
    // Within the band: four of the twelve, TDC's on waist and shoulder and TDCGE's
    // shoulder maximum.
    let within = got
        .iter()
        .flatten()
        .flat_map(|(a, b)| [a, b])
        .filter(|l| **l == Within)
        .count();
    assert_eq!(within, 4);
}
