//! Validates `[controller]` and `[trajectory]`: timing, law, low-pass, gains, M̄ bound, motion.

use hal::MAX_AXES;

use super::{Check, per_axis};
use crate::raw::{RawController, RawTrajectory};
use crate::{
    AxisKind, ConfigError, ControllerParams, DriveParams, JointGains, LawKind, MAX_STICK_WINDOW,
    MAX_TDE_WATCH_WINDOW, NtsmGains, PlantModel, TdeWatch, TrajectoryKind, TrajectoryParams,
};

/// The controller's clock, checked before the rest of the controller: the plant's
/// substep must divide `period_s`.
#[derive(Clone, Copy)]
pub(super) struct Timing {
    pub(super) period_s: f64,
    duration_s: f64,
    evaluate_from_s: f64,
}

/// The control period, the length of a run and the start of the tracking statistics.
pub(super) fn timing(c: &Check<'_>, raw: &RawController) -> Result<Timing, ConfigError> {
    let period_s = c.range("controller.period_s", raw.period_s, 1e-5, true, 1.0)?;
    let duration_s = c.range("controller.duration_s", raw.duration_s, period_s, true, 1e6)?;
    let evaluate_from_s = c
        .range(
            "controller.evaluate_from_s",
            raw.evaluate_from_s,
            0.0,
            true,
            duration_s,
        )
        .map_err(|_| {
            c.fail(
                "controller.evaluate_from_s",
                raw.evaluate_from_s,
                &format!("must be in [0, duration_s = {duration_s})"),
            )
        })?;
    Ok(Timing {
        period_s,
        duration_s,
        evaluate_from_s,
    })
}

/// The desired motion: its kind, frequency and amplitude (in the unit of the axes, all
/// of one kind), and its centre `home`.
pub(super) fn trajectory(
    c: &Check<'_>,
    t: &RawTrajectory,
    drive: &DriveParams,
) -> Result<TrajectoryParams, ConfigError> {
    let (axes, axis) = (drive.axes, &drive.axis);
    let kind = match t.kind.as_str() {
        "sine" => TrajectoryKind::Sine,
        "ramped-sine" => TrajectoryKind::RampedSine,
        other => {
            return Err(c.fail(
                "trajectory.kind",
                format!("{other:?}"),
                "one of \"sine\", \"ramped-sine\"",
            ));
        }
    };
    let omega_rad_s = c.range("trajectory.omega_rad_s", t.omega_rad_s, 0.0, false, 1000.0)?;
    let amplitude = match (axis[0].kind, t.amplitude_deg, t.amplitude_mm) {
        (AxisKind::Rotary, Some(deg), None) => c
            .range("trajectory.amplitude_deg", deg, 0.0, true, 360.0)?
            .to_radians(),
        (AxisKind::Linear, None, Some(mm)) => {
            c.range("trajectory.amplitude_mm", mm, 0.0, true, 1000.0)? / 1000.0
        }
        (AxisKind::Rotary, _, _) => {
            return Err(c.fail(
                "trajectory.amplitude_deg",
                format!("{:?}", t.amplitude_deg),
                "rotary axes take exactly amplitude_deg (not amplitude_mm)",
            ));
        }
        (AxisKind::Linear, _, _) => {
            return Err(c.fail(
                "trajectory.amplitude_mm",
                format!("{:?}", t.amplitude_mm),
                "linear axes take exactly amplitude_mm (not amplitude_deg)",
            ));
        }
    };
    // One amplitude in axis 0's unit serves every joint.
    if axis[..axes].iter().any(|a| a.kind != axis[0].kind) {
        return Err(c.fail(
            "drive.axis",
            "mixed rotary and linear",
            "all axes of one preset must be of one kind",
        ));
    }
    let home = per_axis(
        c,
        "trajectory.home",
        t.home.as_deref(),
        axes,
        [0.0; MAX_AXES],
    )?;
    Ok(TrajectoryParams {
        kind,
        omega_rad_s,
        amplitude,
        home,
    })
}

/// The control law, the low-pass and one set of gains per joint, M̄ within the TDC
/// stability bound where the plant's inertia is a constant.
pub(super) fn controller(
    c: &Check<'_>,
    raw: &RawController,
    timing: Timing,
    model: &PlantModel,
    drive: &DriveParams,
) -> Result<ControllerParams, ConfigError> {
    let axes = drive.axes;
    let Timing {
        period_s,
        duration_s,
        evaluate_from_s,
    } = timing;
    let law = LawKind::parse(&raw.law).ok_or_else(|| {
        c.fail(
            "controller.law",
            format!("{:?}", raw.law),
            &LawKind::allowed(),
        )
    })?;
    let lowpass_cutoff_rad_s = match raw.lowpass_cutoff_rad_s {
        None => None,
        Some(v) => Some(c.positive("controller.lowpass_cutoff_rad_s", v)?),
    };
    if raw.joint.len() != axes {
        return Err(c.fail(
            "controller.joint",
            format!("{} tables", raw.joint.len()),
            &format!("one [[controller.joint]] table per axis ({axes})"),
        ));
    }
    let inertia = model.command_inertia();
    let mut joint = [JointGains {
        mbar: 0.0,
        k_d: 0.0,
        k_p: 0.0,
        k_ge: 0.0,
        k_sa: 0.0,
        phi: 0.0,
        mbar_stick: 0.0,
        stick_band: 0.0,
        stick_window: 2,
        ntsm: NtsmGains::default(),
    }; MAX_AXES];
    for (i, g) in raw.joint.iter().enumerate() {
        let key = |k: &str| format!("controller.joint[{i}].{k}");
        let mbar = match inertia {
            Some(m) => c.range(&key("mbar"), g.mbar, 0.0, false, 2.0 * m).map_err(|_| {
                c.fail(&key("mbar"), g.mbar, &format!("must satisfy the TDC stability bound 0 < mbar < 2·M = {} (M = {} for this plant)", round6(2.0 * m), round6(m)))
            })?,
            None => c.positive(&key("mbar"), g.mbar)?,
        };
        let wn = c.range(
            &key("natural_frequency_rad_s"),
            g.natural_frequency_rad_s,
            0.0,
            false,
            0.5 * std::f64::consts::PI / period_s,
        )?;
        let zeta = c.range(&key("damping_ratio"), g.damping_ratio, 0.0, false, 100.0)?;
        let k_ge = c.range(&key("k_ge_per_s"), g.k_ge_per_s, 0.0, true, 1.0 / period_s)?;
        let k_sa = c.non_negative(&key("k_sa"), g.k_sa)?;
        let phi = c.non_negative(&key("phi"), g.phi)?;
        let mbar_stick = match (g.mbar_stick, inertia) {
            (None, _) => mbar,
            (Some(v), Some(m)) => c.range(&key("mbar_stick"), v, 0.0, false, 2.0 * m).map_err(|_| {
                c.fail(&key("mbar_stick"), v, &format!("must satisfy the TDC stability bound 0 < mbar_stick < 2·M = {} (M = {} for this plant)", round6(2.0 * m), round6(m)))
            })?,
            (Some(v), None) => c.positive(&key("mbar_stick"), v)?,
        };
        let resolution = drive.axis[i].encoder.resolution();
        let stick_band = match g.stick_band_counts {
            None => 0.0,
            Some(b) => c.range(&key("stick_band_counts"), b, 0.0, true, 1e3)?,
        } * resolution;
        let stick_window = match g.stick_window_periods {
            None => 3,
            Some(w) if (2..=MAX_STICK_WINDOW as u32).contains(&w) => w as usize,
            Some(w) => {
                return Err(c.fail(
                    &key("stick_window_periods"),
                    w,
                    &format!("must be a whole number of periods from 2 to {MAX_STICK_WINDOW}"),
                ));
            }
        };
        let ntsm = ntsm_gains(c, i, g)?;
        if law == LawKind::Tdcntsm {
            let missing = [
                ("ntsm_beta", g.ntsm_beta),
                ("ntsm_gamma", g.ntsm_gamma),
                ("ntsm_k", g.ntsm_k),
                ("ntsm_phi", g.ntsm_phi),
            ]
            .into_iter()
            .find(|(_, v)| v.is_none());
            if let Some((k, _)) = missing {
                return Err(c.fail(
                    &key(k),
                    "missing",
                    "law tdcntsm needs ntsm_beta > 0, ntsm_gamma in (1, 2), ntsm_k ≥ 0 and \
                     ntsm_phi > 0 on every joint",
                ));
            }
        }
        if law.has_gradient_estimator() && k_ge == 0.0 {
            return Err(c.fail(
                &key("k_ge_per_s"),
                k_ge,
                &format!(
                    "law {} needs k_ge_per_s in (0, {})",
                    law.name(),
                    1.0 / period_s
                ),
            ));
        }
        if law == LawKind::Tdcsa && (k_sa == 0.0 || phi == 0.0) {
            return Err(c.fail(
                &key(if k_sa == 0.0 { "k_sa" } else { "phi" }),
                0,
                "law tdcsa needs k_sa > 0 and phi > 0",
            ));
        }
        joint[i] = JointGains {
            mbar,
            k_d: 2.0 * zeta * wn,
            k_p: wn * wn,
            k_ge,
            k_sa,
            phi,
            mbar_stick,
            stick_band,
            stick_window,
            ntsm,
        };
    }
    let tde_watch = TdeWatch {
        window: match raw.tde_watch_window_s {
            None => ((0.2 / period_s).round() as usize).clamp(10, MAX_TDE_WATCH_WINDOW),
            Some(w) => {
                let hi = MAX_TDE_WATCH_WINDOW as f64 * period_s;
                let w = c
                    .range(
                        "controller.tde_watch_window_s",
                        w,
                        10.0 * period_s,
                        true,
                        hi + 1e-12,
                    )
                    .map_err(|_| {
                        c.fail(
                            "controller.tde_watch_window_s",
                            w,
                            &format!(
                                "must be a finite number of s in [10·period_s, \
                                 {MAX_TDE_WATCH_WINDOW}·period_s] = [{}, {}]",
                                round6(10.0 * period_s),
                                round6(hi)
                            ),
                        )
                    })?;
                ((w / period_s).round() as usize).clamp(10, MAX_TDE_WATCH_WINDOW)
            }
        },
        fraction: match raw.tde_watch_fraction {
            None => 0.5,
            Some(f) => {
                if !(f.is_finite() && f > 0.0 && f <= 1.0) {
                    return Err(c.fail(
                        "controller.tde_watch_fraction",
                        f,
                        "must be a finite number in (0, 1]",
                    ));
                }
                f
            }
        },
    };
    Ok(ControllerParams {
        period_s,
        duration_s,
        evaluate_from_s,
        law,
        lowpass_cutoff_rad_s,
        joint,
        envelope: [crate::AxisEnvelope::OPEN; MAX_AXES],
        goal_time_s: match raw.goal_time_s {
            Some(g) => c.range("controller.goal_time_s", g, 0.0, true, 3600.0)?,
            None => 1.0,
        },
        setpoint_timeout_s: match raw.setpoint_timeout_s {
            Some(g) => c.range("controller.setpoint_timeout_s", g, period_s, true, 1.0)?,
            None => (20.0 * period_s).min(1.0),
        },
        tde_watch,
    })
}

/// TDCNTSM's gains of joint `i`, each checked where given (zero where absent).
fn ntsm_gains(
    c: &Check<'_>,
    i: usize,
    g: &crate::raw::RawJointGains,
) -> Result<NtsmGains, ConfigError> {
    let key = |k: &str| format!("controller.joint[{i}].{k}");
    let gamma = match g.ntsm_gamma {
        None => 0.0,
        Some(v) if v.is_finite() && v > 1.0 && v < 2.0 => v,
        Some(v) => {
            return Err(c.fail(
                &key("ntsm_gamma"),
                v,
                "must be a finite number in (1, 2), open: γ ≤ 1 makes the manifold \
                 singular, γ ≥ 2 its reaching law",
            ));
        }
    };
    let opt = |k: &str, v: Option<f64>, positive: bool| match v {
        None => Ok(0.0),
        Some(v) if positive => c.positive(&key(k), v),
        Some(v) => c.non_negative(&key(k), v),
    };
    Ok(NtsmGains {
        beta: opt("ntsm_beta", g.ntsm_beta, true)?,
        gamma,
        k: opt("ntsm_k", g.ntsm_k, false)?,
        phi: opt("ntsm_phi", g.ntsm_phi, true)?,
    })
}

/// Where the plant's inertia depends on the configuration (the RRR arm), M̄ (and TDCGS's
/// `mbar_stick`) within the TDC stability bound ‖I − M(θ)⁻¹·M̄‖ < 1 at every position of
/// the envelope (a grid over its soft limits: M does not depend on the first joint, whose
/// turn about the base's vertical is a symmetry of the arm). Refused with the same words
/// as the constant-inertia plants' bound, naming the joint whose M̄ is farthest from its
/// own M_ii.
pub(super) fn arm_bound(
    c: &Check<'_>,
    params: &ControllerParams,
    model: &PlantModel,
) -> Result<(), ConfigError> {
    use crate::ARM_JOINTS;
    let Some(arm) = crate::arm::ArmModel::new(model) else {
        return Ok(());
    };
    const N: usize = 25;
    let env = &params.envelope;
    let at = |j: usize, k: usize| {
        let (lo, hi) = (env[j].position_min, env[j].position_max);
        lo + (hi - lo) * k as f64 / (N - 1) as f64
    };
    let waist = 0.5 * (env[0].position_min + env[0].position_max);
    for (name, pick) in [
        ("mbar", (|g: &JointGains| g.mbar) as fn(&JointGains) -> f64),
        ("mbar_stick", |g: &JointGains| g.mbar_stick),
    ] {
        let mbar: [f64; ARM_JOINTS] = core::array::from_fn(|j| pick(&params.joint[j]));
        let (mut worst, mut worst_q) = (0.0f64, [0.0; ARM_JOINTS]);
        let mut m_lo = [f64::INFINITY; ARM_JOINTS];
        let mut diagonal = [0.0f64; ARM_JOINTS];
        for a in 0..N {
            for b in 0..N {
                let q = [waist, at(1, a), at(2, b)];
                let norm = arm.tdc_bound(&q, &mbar);
                // A NaN norm (never, for a validated model) is the worst.
                if norm.is_nan() || norm >= worst {
                    (worst, worst_q) = (norm, q);
                }
                let mc = arm.command_inertia(&nalgebra::Vector3::from(q));
                for j in 0..ARM_JOINTS {
                    m_lo[j] = m_lo[j].min(mc[j]);
                    diagonal[j] = diagonal[j].max((1.0 - mbar[j] / mc[j]).abs());
                }
            }
        }
        if worst < 1.0 {
            continue;
        }
        let j = (0..ARM_JOINTS)
            .max_by(|x, y| diagonal[*x].total_cmp(&diagonal[*y]))
            .unwrap_or(0);
        let q = worst_q.map(round6);
        return Err(c.fail(
            &format!("controller.joint[{j}].{name}"),
            mbar[j],
            &format!(
                "must satisfy the TDC stability bound ‖I − M(θ)⁻¹·M̄‖ < 1 over the \
                 envelope's positions (for joint {j} alone: 0 < {name} < 2·M = {}, M = {} \
                 for this plant, its least M_ii there); with these M̄ the norm reaches {} \
                 at θ = {q:?} rad",
                round6(2.0 * m_lo[j]),
                round6(m_lo[j]),
                round6(worst)
            ),
        ));
    }
    Ok(())
}

/// A number as people write it: six decimals at most, no binary noise.
fn round6(x: f64) -> f64 {
    (x * 1e6).round() / 1e6
}
