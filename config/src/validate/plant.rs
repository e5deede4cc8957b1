//! Validates `[plant]`: the model (pendulum, JTM10, RRR arm), substep, friction, start, faults.

use hal::{CommandMode, MAX_AXES};

use super::{Check, per_axis};
use crate::raw::{PerAxis, RawFriction, RawPlant, RawPreset};
use crate::{
    AxisKind, AxisParams, AxisRealism, ConfigError, DriveParams, FrictionParams,
    MAX_LATENCY_PERIODS, PlantModel, PlantParams,
};

/// The plant model, checked against the drive it is wired to (number and kind of axes,
/// command mode).
pub(super) fn model(
    c: &Check<'_>,
    raw: &RawPreset,
    drive: &DriveParams,
) -> Result<PlantModel, ConfigError> {
    let (mode, axes, axis) = (drive.mode, drive.axes, &drive.axis);
    let p = &raw.plant;
    let model = match p.model.as_str() {
        "pendulum" => {
            let Some(pd) = &p.pendulum else {
                return Err(c.fail(
                    "plant.pendulum",
                    "missing",
                    "a [plant.pendulum] table is required for model \"pendulum\"",
                ));
            };
            expect_axes(c, "plant.model", "pendulum", axes, 1)?;
            expect_mode(c, "pendulum", mode, CommandMode::Torque)?;
            PlantModel::Pendulum {
                mass_kg: c.positive("plant.pendulum.mass_kg", pd.mass_kg)?,
                length_m: c.positive("plant.pendulum.length_m", pd.length_m)?,
                gravity_m_s2: c.non_negative("plant.pendulum.gravity_m_s2", pd.gravity_m_s2)?,
            }
        }
        "jtm10" => {
            let Some(j) = &p.jtm10 else {
                return Err(c.fail(
                    "plant.jtm10",
                    "missing",
                    "a [plant.jtm10] table is required for model \"jtm10\"",
                ));
            };
            expect_axes(c, "plant.model", "jtm10", axes, 1)?;
            expect_mode(c, "jtm10", mode, CommandMode::Voltage)?;
            if axis[0].kind != AxisKind::Linear {
                return Err(c.fail(
                    "drive.axis[0].encoder",
                    "\"rotary\"",
                    "the JTM10 is a linear motor: \"linear\"",
                ));
            }
            PlantModel::Jtm10 {
                mass_kg: c.positive("plant.jtm10.mass_kg", j.mass_kg)?,
                force_constant_n_per_a: c.positive(
                    "plant.jtm10.force_constant_n_per_a",
                    j.force_constant_n_per_a,
                )?,
                resistance_ohm: c.positive("plant.jtm10.resistance_ohm", j.resistance_ohm)?,
                back_emf_v_s_per_m: c
                    .non_negative("plant.jtm10.back_emf_v_s_per_m", j.back_emf_v_s_per_m)?,
            }
        }
        "rrr-arm" => rrr_arm(c, raw, mode, &axis[..axes])?,
        other => {
            return Err(c.fail(
                "plant.model",
                format!("{other:?}"),
                "one of \"pendulum\", \"jtm10\", \"rrr-arm\"",
            ));
        }
    };
    Ok(model)
}

/// How the plant is stepped and disturbed: substep, noise and friction, checked.
pub(super) struct Stepping {
    substep_s: f64,
    noise_counts: [f64; MAX_AXES],
    friction: [FrictionParams; MAX_AXES],
}

/// The integrator substep (a whole fraction of the control period `period_s`), the
/// sensor noise and one friction table per axis.
pub(super) fn stepping(
    c: &Check<'_>,
    p: &RawPlant,
    period_s: f64,
    axes: usize,
) -> Result<Stepping, ConfigError> {
    let substep_s = c.range("plant.substep_s", p.substep_s, 1e-7, true, period_s + 1e-15)?;
    let ratio = period_s / substep_s;
    if (ratio - ratio.round()).abs() > 1e-6 {
        return Err(c.fail(
            "plant.substep_s",
            substep_s,
            &format!("must divide controller.period_s = {period_s} into a whole number of steps"),
        ));
    }
    let noise_counts = values(
        c,
        "plant.noise_counts",
        Some(&p.noise_counts),
        axes,
        Bounds::new(0.0, true, 1e6),
    )?;
    if p.friction.len() != axes {
        return Err(c.fail(
            "plant.friction",
            format!("{} tables", p.friction.len()),
            &format!("one [[plant.friction]] table per axis ({axes})"),
        ));
    }
    let mut friction = [FrictionParams::NONE; MAX_AXES];
    for (i, f) in p.friction.iter().enumerate() {
        friction[i] = friction_params(c, i, f)?;
    }
    Ok(Stepping {
        substep_s,
        noise_counts,
        friction,
    })
}

/// The initial joint positions; by default the trajectory's `home`.
pub(super) fn initial_position(
    c: &Check<'_>,
    p: &RawPlant,
    axes: usize,
    home: [f64; MAX_AXES],
) -> Result<[f64; MAX_AXES], ConfigError> {
    per_axis(
        c,
        "plant.initial_position",
        p.initial_position.as_deref(),
        axes,
        home,
    )
}

/// The plant's parameters from its parts checked before, and last the injected fault.
pub(super) fn params(
    c: &Check<'_>,
    p: &RawPlant,
    model: PlantModel,
    stepping: Stepping,
    initial_position: [f64; MAX_AXES],
    drive: &DriveParams,
    period_s: f64,
) -> Result<PlantParams, ConfigError> {
    let axes = drive.axes;
    Ok(PlantParams {
        model,
        substep_s: stepping.substep_s,
        seed: p.seed,
        noise_counts: stepping.noise_counts,
        initial_position,
        enable_delay_s: c.range("plant.enable_delay_s", p.enable_delay_s, 0.0, true, 60.0)?,
        friction: stepping.friction,
        faults: faults(c, &p.fault, axes, period_s)?,
        realism: realism(c, p, &model, drive)?,
    })
}

/// A per-axis key's allowed range: finite, above `lo` (or at it when `lo_inclusive`),
/// below `hi`.
#[derive(Clone, Copy)]
struct Bounds {
    lo: f64,
    lo_inclusive: bool,
    hi: f64,
}

impl Bounds {
    const fn new(lo: f64, lo_inclusive: bool, hi: f64) -> Self {
        Self {
            lo,
            lo_inclusive,
            hi,
        }
    }
}

/// One value for every axis or one per axis, each checked; `default` where absent.
fn values_or(
    c: &Check<'_>,
    key: &str,
    v: Option<&PerAxis>,
    axes: usize,
    default: f64,
    b: Bounds,
) -> Result<[f64; MAX_AXES], ConfigError> {
    let mut out = [default; MAX_AXES];
    match v {
        None => {}
        Some(PerAxis::All(x)) => {
            let x = c.range(key, *x, b.lo, b.lo_inclusive, b.hi)?;
            out[..axes].fill(x);
        }
        Some(PerAxis::Each(list)) => {
            if list.len() != axes {
                return Err(c.fail(
                    key,
                    format!("{list:?}"),
                    &format!("one value for every axis, or a list of one per axis ({axes})"),
                ));
            }
            for (i, x) in list.iter().enumerate() {
                out[i] = c.range(&format!("{key}[{i}]"), *x, b.lo, b.lo_inclusive, b.hi)?;
            }
        }
    }
    Ok(out)
}

fn values(
    c: &Check<'_>,
    key: &str,
    v: Option<&PerAxis>,
    axes: usize,
    b: Bounds,
) -> Result<[f64; MAX_AXES], ConfigError> {
    values_or(c, key, v, axes, 0.0, b)
}

/// Whole numbers from 0 to `max`, one for every axis or one per axis.
fn whole(
    c: &Check<'_>,
    key: &str,
    v: Option<&PerAxis>,
    axes: usize,
    max: u32,
) -> Result<[u32; MAX_AXES], ConfigError> {
    let allowed = format!("must be a whole number from 0 to {max}");
    let x = values(
        c,
        key,
        v,
        axes,
        Bounds::new(0.0, true, f64::from(max) + 0.5),
    )
    .map_err(|e| match e {
        ConfigError::Invalid { key, value, .. } => c.fail(&key, value, &allowed),
        e => e,
    })?;
    let mut out = [0; MAX_AXES];
    for i in 0..axes {
        if x[i].fract() != 0.0 {
            let k = match v {
                Some(PerAxis::Each(_)) => format!("{key}[{i}]"),
                _ => key.to_owned(),
            };
            return Err(c.fail(&k, x[i], &allowed));
        }
        out[i] = x[i] as u32;
    }
    Ok(out)
}

/// The per-axis key name for axis `i` as the preset wrote it.
fn axis_key(key: &str, v: Option<&PerAxis>, i: usize) -> String {
    match v {
        Some(PerAxis::Each(_)) => format!("{key}[{i}]"),
        _ => key.to_owned(),
    }
}

/// `[plant.encoder]`, `[plant.drive]`, `[plant.transmission]` and
/// `plant.friction_spread`: each element off unless its key is set.
fn realism(
    c: &Check<'_>,
    p: &RawPlant,
    model: &PlantModel,
    drive: &DriveParams,
) -> Result<[AxisRealism; MAX_AXES], ConfigError> {
    let axes = drive.axes;
    let (e, d, t) = (&p.encoder, &p.drive, &p.transmission);
    let unit = Bounds::new(0.0, true, 1.0);
    let spread = values(
        c,
        "plant.friction_spread",
        Some(&p.friction_spread),
        axes,
        unit,
    )?;
    let cyclic = values(
        c,
        "plant.encoder.cyclic_counts",
        e.cyclic_counts.as_ref(),
        axes,
        Bounds::new(0.0, true, 1e3),
    )?;
    let cyclic_period = values_or(
        c,
        "plant.encoder.cyclic_period_counts",
        e.cyclic_period_counts.as_ref(),
        axes,
        4.0,
        Bounds::new(0.0, false, 1e9),
    )?;
    let max_latency = MAX_LATENCY_PERIODS as u32;
    let command_latency = whole(
        c,
        "plant.drive.command_latency_periods",
        d.command_latency_periods.as_ref(),
        axes,
        max_latency,
    )?;
    let feedback_latency = whole(
        c,
        "plant.drive.feedback_latency_periods",
        d.feedback_latency_periods.as_ref(),
        axes,
        max_latency,
    )?;
    let bandwidth = values(
        c,
        "plant.drive.current_bandwidth_hz",
        d.current_bandwidth_hz.as_ref(),
        axes,
        Bounds::new(0.0, true, 1e6),
    )?;
    let ripple = values(
        c,
        "plant.drive.ripple_fraction",
        d.ripple_fraction.as_ref(),
        axes,
        unit,
    )?;
    let cogging = values(
        c,
        "plant.drive.cogging",
        d.cogging.as_ref(),
        axes,
        Bounds::new(0.0, true, 1e6),
    )?;
    let per_rev = values(
        c,
        "plant.drive.ripple_per_rev",
        d.ripple_per_rev.as_ref(),
        axes,
        Bounds::new(0.0, true, 1e4),
    )?;
    let pitch = values(
        c,
        "plant.drive.ripple_pitch_m",
        d.ripple_pitch_m.as_ref(),
        axes,
        Bounds::new(0.0, true, 10.0),
    )?;
    let dac_bits = whole(c, "plant.drive.dac_bits", d.dac_bits.as_ref(), axes, 32)?;
    let dac_range = values(
        c,
        "plant.drive.dac_range_v",
        d.dac_range_v.as_ref(),
        axes,
        Bounds::new(0.0, true, 1e4),
    )?;
    let stiffness = values(
        c,
        "plant.transmission.stiffness_n_m_per_rad",
        t.stiffness_n_m_per_rad.as_ref(),
        axes,
        Bounds::new(0.0, true, 1e9),
    )?;
    let damping = values(
        c,
        "plant.transmission.damping_n_m_s_per_rad",
        t.damping_n_m_s_per_rad.as_ref(),
        axes,
        Bounds::new(0.0, true, 1e6),
    )?;
    let backlash = values(
        c,
        "plant.transmission.backlash_rad",
        t.backlash_rad.as_ref(),
        axes,
        Bounds::new(0.0, true, 0.1),
    )?;
    let motor_fraction = values(
        c,
        "plant.transmission.motor_friction_fraction",
        t.motor_friction_fraction.as_ref(),
        axes,
        Bounds::new(0.0, true, 1.0 + f64::EPSILON),
    )?;
    let arm = matches!(model, PlantModel::RrrArm { .. });
    let mut out = [AxisRealism::IDEAL; MAX_AXES];
    for i in 0..axes {
        let kind = drive.axis[i].kind;
        // The ripple's spatial period, from the harmonic the axis' kind takes.
        let wants_ripple = ripple[i] > 0.0 || cogging[i] > 0.0;
        let ripple_period = match kind {
            AxisKind::Rotary => {
                let key = axis_key("plant.drive.ripple_per_rev", d.ripple_per_rev.as_ref(), i);
                if pitch[i] > 0.0 {
                    return Err(c.fail(
                        &axis_key("plant.drive.ripple_pitch_m", d.ripple_pitch_m.as_ref(), i),
                        pitch[i],
                        "a rotary axis takes plant.drive.ripple_per_rev",
                    ));
                }
                if wants_ripple && per_rev[i] == 0.0 {
                    return Err(c.fail(
                        &key,
                        "missing",
                        "ripple or cogging on a rotary axis needs its cycles per motor revolution (> 0)",
                    ));
                }
                let gear = drive.axis[i].wire.gear_ratio;
                if per_rev[i] > 0.0 {
                    std::f64::consts::TAU / (gear * per_rev[i])
                } else {
                    0.0
                }
            }
            AxisKind::Linear => {
                let key = axis_key("plant.drive.ripple_pitch_m", d.ripple_pitch_m.as_ref(), i);
                if per_rev[i] > 0.0 {
                    return Err(c.fail(
                        &axis_key("plant.drive.ripple_per_rev", d.ripple_per_rev.as_ref(), i),
                        per_rev[i],
                        "a linear axis takes plant.drive.ripple_pitch_m",
                    ));
                }
                if wants_ripple && pitch[i] == 0.0 {
                    return Err(c.fail(
                        &key,
                        "missing",
                        "ripple or cogging on a linear axis needs its spatial period (> 0 m)",
                    ));
                }
                pitch[i]
            }
        };
        if dac_bits[i] > 0 {
            if drive.mode != CommandMode::Voltage {
                return Err(c.fail(
                    &axis_key("plant.drive.dac_bits", d.dac_bits.as_ref(), i),
                    dac_bits[i],
                    "a DAC is simulated for voltage drives only (drive.mode = \"voltage\")",
                ));
            }
            if dac_range[i] == 0.0 {
                return Err(c.fail(
                    &axis_key("plant.drive.dac_range_v", d.dac_range_v.as_ref(), i),
                    "missing",
                    "a DAC of dac_bits needs its full scale, > 0 V",
                ));
            }
        }
        if !arm && stiffness[i] > 0.0 {
            return Err(c.fail(
                &axis_key(
                    "plant.transmission.stiffness_n_m_per_rad",
                    t.stiffness_n_m_per_rad.as_ref(),
                    i,
                ),
                stiffness[i],
                "a compliant transmission is simulated for model \"rrr-arm\" only (0: rigid)",
            ));
        }
        for (name, v, x) in [
            (
                "damping_n_m_s_per_rad",
                t.damping_n_m_s_per_rad.as_ref(),
                damping[i],
            ),
            ("backlash_rad", t.backlash_rad.as_ref(), backlash[i]),
            (
                "motor_friction_fraction",
                t.motor_friction_fraction.as_ref(),
                motor_fraction[i],
            ),
        ] {
            if x > 0.0 && stiffness[i] == 0.0 {
                return Err(c.fail(
                    &axis_key(&format!("plant.transmission.{name}"), v, i),
                    x,
                    "a rigid transmission has none: set plant.transmission.\
                     stiffness_n_m_per_rad > 0 for a two-mass joint",
                ));
            }
        }
        out[i] = AxisRealism {
            cyclic_counts: cyclic[i],
            cyclic_period_counts: cyclic_period[i],
            command_latency: command_latency[i] as usize,
            feedback_latency: feedback_latency[i] as usize,
            current_bandwidth_hz: bandwidth[i],
            ripple_fraction: ripple[i],
            cogging: cogging[i],
            ripple_period: if wants_ripple { ripple_period } else { 0.0 },
            dac_bits: dac_bits[i],
            dac_range: dac_range[i],
            stiffness: stiffness[i],
            damping: damping[i],
            backlash: backlash[i],
            motor_friction_fraction: motor_fraction[i],
            friction_spread: spread[i],
        };
    }
    Ok(out)
}

fn expect_axes(
    c: &Check<'_>,
    key: &str,
    model: &str,
    got: usize,
    want: usize,
) -> Result<(), ConfigError> {
    if got == want {
        Ok(())
    } else {
        Err(c.fail(
            key,
            format!("{model:?} with {got} [[drive.axis]]"),
            &format!("model {model:?} has exactly {want} axis"),
        ))
    }
}

fn expect_mode(
    c: &Check<'_>,
    model: &str,
    got: CommandMode,
    want: CommandMode,
) -> Result<(), ConfigError> {
    if got == want {
        Ok(())
    } else {
        Err(c.fail(
            "drive.mode",
            format!("{got:?}").to_lowercase(),
            &format!("model {model:?} takes {:?} commands", want).to_lowercase(),
        ))
    }
}

fn friction_params(
    c: &Check<'_>,
    i: usize,
    f: &RawFriction,
) -> Result<FrictionParams, ConfigError> {
    let key = |k: &str| format!("plant.friction[{i}].{k}");
    let coulomb = c.non_negative(&key("coulomb"), f.coulomb)?;
    let stiction = match f.stiction {
        None => coulomb,
        Some(s) => c
            .range(&key("stiction"), s, coulomb, true, f64::INFINITY)
            .map_err(|_| {
                c.fail(
                    &key("stiction"),
                    s,
                    &format!("must be a finite number ≥ coulomb ({coulomb})"),
                )
            })?,
    };
    Ok(FrictionParams {
        coulomb,
        stiction,
        viscous: c.non_negative(&key("viscous"), f.viscous)?,
        stribeck_velocity: c.non_negative(&key("stribeck_velocity"), f.stribeck_velocity)?,
    })
}

/// Model "rrr-arm": the 3-DOF spatial arm standing in for the Faraman-AT2.
fn rrr_arm(
    c: &Check<'_>,
    raw: &RawPreset,
    mode: CommandMode,
    axis: &[AxisParams],
) -> Result<PlantModel, ConfigError> {
    use crate::{ARM_JOINTS, ArmLink};
    let Some(arm) = &raw.plant.rrr_arm else {
        return Err(c.fail(
            "plant.rrr_arm",
            "missing",
            "a [plant.rrr_arm] table is required for model \"rrr-arm\"",
        ));
    };
    expect_axes(c, "plant.model", "rrr-arm", axis.len(), ARM_JOINTS)?;
    expect_mode(c, "rrr-arm", mode, CommandMode::Torque)?;
    let mut gear_ratio = [0.0; ARM_JOINTS];
    let mut motor_inertia_kg_m2 = [0.0; ARM_JOINTS];
    let mut motor_continuous_torque_n_m = [0.0; ARM_JOINTS];
    for i in 0..ARM_JOINTS {
        if axis[i].kind != AxisKind::Rotary {
            return Err(c.fail(
                &format!("drive.axis[{i}].encoder"),
                "\"linear\"",
                "the arm's joints are revolute: \"rotary\"",
            ));
        }
        let key = format!("plant.rrr_arm.gear_ratio[{i}]");
        let g = c.range(&key, arm.gear_ratio[i], 1.0, true, 10_000.0)?;
        let axis_gear = raw.drive.axis[i].gear_ratio.unwrap_or(f64::NAN);
        if (g - axis_gear).abs() > 1e-12 * g || axis_gear.is_nan() {
            return Err(c.fail(
                &key,
                g,
                &format!(
                    "must equal drive.axis[{i}].gear_ratio = {axis_gear}: the encoder sits on \
                     the motor shaft"
                ),
            ));
        }
        gear_ratio[i] = g;
        motor_inertia_kg_m2[i] = c.range(
            &format!("plant.rrr_arm.motor_inertia_kg_m2[{i}]"),
            arm.motor_inertia_kg_m2[i],
            0.0,
            false,
            1.0,
        )?;
        let key = format!("plant.rrr_arm.motor_continuous_torque_n_m[{i}]");
        let cont = c.positive(&key, arm.motor_continuous_torque_n_m[i])?;
        if axis[i].command_limit < cont {
            return Err(c.fail(
                &format!("drive.axis[{i}].command_limit"),
                axis[i].command_limit,
                &format!(
                    "the drive's peak limit must be at least the motor's continuous rating \
                     ({key} = {cont})"
                ),
            ));
        }
        motor_continuous_torque_n_m[i] = cont;
    }
    let gravity_m_s2 = c.range(
        "plant.rrr_arm.gravity_m_s2",
        arm.gravity_m_s2,
        0.0,
        true,
        100.0,
    )?;
    if arm.link.len() != ARM_JOINTS {
        return Err(c.fail(
            "plant.rrr_arm.link",
            format!("{} tables", arm.link.len()),
            &format!("exactly {ARM_JOINTS} [[plant.rrr_arm.link]] tables, base to tip"),
        ));
    }
    let mut link = [ArmLink {
        dh_a_m: 0.0,
        dh_alpha_rad: 0.0,
        dh_d_m: 0.0,
        dh_theta_offset_rad: 0.0,
        mass_kg: 0.0,
        com_m: [0.0; 3],
        inertia_kg_m2: [[0.0; 3]; 3],
    }; ARM_JOINTS];
    for (i, l) in arm.link.iter().enumerate() {
        let key = |k: &str| format!("plant.rrr_arm.link[{i}].{k}");
        let tau = std::f64::consts::TAU;
        let mut com_m = [0.0; 3];
        for (k, x) in l.com_m.iter().enumerate() {
            com_m[k] = c.range(&format!("{}[{k}]", key("com_m")), *x, -10.0, true, 10.0)?;
        }
        let inertia_kg_m2 = l.inertia_kg_m2;
        for (r, row) in inertia_kg_m2.iter().enumerate() {
            for (k, v) in row.iter().enumerate() {
                let key = format!("{}[{r}][{k}]", key("inertia_kg_m2"));
                c.range(&key, *v, -1e3, true, 1e3)?;
            }
        }
        if !is_physical_inertia(&inertia_kg_m2) {
            return Err(c.fail(
                &key("inertia_kg_m2"),
                format!("{inertia_kg_m2:?}"),
                "must be a rigid body's inertia tensor about its centre of mass: symmetric, \
                 positive semi-definite, principal moments obeying the triangle inequality \
                 (I1 ≤ I2 + I3)",
            ));
        }
        link[i] = ArmLink {
            dh_a_m: c.range(&key("dh_a_m"), l.dh_a_m, -10.0, true, 10.0)?,
            dh_alpha_rad: c.range(&key("dh_alpha_rad"), l.dh_alpha_rad, -tau, true, tau)?,
            dh_d_m: c.range(&key("dh_d_m"), l.dh_d_m, -10.0, true, 10.0)?,
            dh_theta_offset_rad: c.range(
                &key("dh_theta_offset_rad"),
                l.dh_theta_offset_rad,
                -tau,
                true,
                tau,
            )?,
            mass_kg: c.range(&key("mass_kg"), l.mass_kg, 0.0, true, 1e3)?,
            com_m,
            inertia_kg_m2,
        };
    }
    Ok(PlantModel::RrrArm {
        gear_ratio,
        gravity_m_s2,
        link,
        motor_inertia_kg_m2,
        motor_continuous_torque_n_m,
    })
}

/// Whether `i` can be the inertia tensor of a rigid body about its centre of mass: it
/// and its second moment of mass `tr(I)/2·1 − I` are symmetric positive semi-definite
/// (the latter is the triangle inequality of the principal moments).
fn is_physical_inertia(i: &[[f64; 3]; 3]) -> bool {
    let scale = i[0][0].abs() + i[1][1].abs() + i[2][2].abs();
    let asymmetric = [(0, 1), (0, 2), (1, 2)]
        .iter()
        .any(|&(r, k)| (i[r][k] - i[k][r]).abs() > 1e-9 * scale);
    if asymmetric {
        return false;
    }
    let half_trace = 0.5 * (i[0][0] + i[1][1] + i[2][2]);
    let mut second = [[0.0; 3]; 3];
    for r in 0..3 {
        for k in 0..3 {
            second[r][k] = if r == k { half_trace } else { 0.0 } - i[r][k];
        }
    }
    is_psd3(i, scale) && is_psd3(&second, scale)
}

/// Positive semi-definiteness of a symmetric 3×3 matrix by all its principal minors,
/// each allowed to fall short of zero by a rounding tolerance relative to `scale`.
fn is_psd3(m: &[[f64; 3]; 3], scale: f64) -> bool {
    let eps = 1e-9;
    let minor2 = |a: usize, b: usize| m[a][a] * m[b][b] - m[a][b] * m[b][a];
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    (0..3).all(|k| m[k][k] >= -eps * scale)
        && [(0, 1), (0, 2), (1, 2)]
            .iter()
            .all(|&(a, b)| minor2(a, b) >= -eps * scale * scale)
        && det >= -eps * scale * scale * scale
}

/// `[[plant.fault]]`: each entry names a kind, exactly one of `at_s` and `at_cycle`,
/// and the keys its kind needs and no other.
fn faults(
    c: &Check<'_>,
    raw: &[crate::raw::RawFault],
    axes: usize,
    period_s: f64,
) -> Result<crate::FaultSchedule, ConfigError> {
    use crate::{FaultKind, MAX_FAULTS, ScheduledFault};
    const KINDS: &str = "encoder_jump, encoder_frozen, noise_burst, torque_step, \
                         device_error, feedback_dropped, feedback_delayed or kill";
    let mut out = crate::FaultSchedule::NONE;
    if raw.len() > MAX_FAULTS {
        return Err(c.fail(
            "plant.fault",
            format!("{} entries", raw.len()),
            &format!("at most {MAX_FAULTS}"),
        ));
    }
    for (n, f) in raw.iter().enumerate() {
        let key = |k: &str| format!("plant.fault[{n}].{k}");
        // Which of the optional keys this kind takes (a device error lasts for good
        // unless it is given a duration: a transient read failure).
        let (needs_duration, counts, value, delay) = match f.kind.as_str() {
            "encoder_jump" => (false, true, false, false),
            "encoder_frozen" | "feedback_dropped" => (true, false, false, false),
            "noise_burst" => (true, true, false, false),
            "torque_step" => (true, false, true, false),
            "feedback_delayed" => (true, false, false, true),
            "device_error" => (f.duration_s.is_some(), false, false, false),
            "kill" => (false, false, false, false),
            other => {
                return Err(c.fail(
                    &key("kind"),
                    format!("{other:?}"),
                    &format!("must be {KINDS}"),
                ));
            }
        };
        for (name, given, wanted) in [
            ("duration_s", f.duration_s.is_some(), needs_duration),
            ("counts", f.counts.is_some(), counts),
            ("value", f.value.is_some(), value),
            ("delay_ms", f.delay_ms.is_some(), delay),
        ] {
            if given != wanted {
                let allowed = if wanted {
                    format!("a {} fault needs it", f.kind)
                } else {
                    format!("not a key of a {} fault", f.kind)
                };
                return Err(c.fail(
                    &key(name),
                    if given { "given" } else { "missing" },
                    &allowed,
                ));
            }
        }
        if f.axis >= axes {
            return Err(c.fail(
                &key("axis"),
                f.axis,
                &format!("must be an axis index, 0 to {}", axes - 1),
            ));
        }
        let at_ns = match (f.at_s, f.at_cycle) {
            (Some(s), None) => (c.range(&key("at_s"), s, 0.0, true, 1e6)? * 1e9).round() as u64,
            // On the stamps' own grid: k periods of whole nanoseconds.
            (None, Some(k)) if k <= 1_000_000_000 => k * (period_s * 1e9).round() as u64,
            (None, Some(k)) => return Err(c.fail(&key("at_cycle"), k, "must be at most 1e9")),
            _ => {
                return Err(c.fail(
                    &key("at_s"),
                    if f.at_s.is_some() {
                        "given with at_cycle"
                    } else {
                        "missing"
                    },
                    "exactly one of at_s and at_cycle",
                ));
            }
        };
        let duration_ns = match f.duration_s {
            Some(d) => (c.range(&key("duration_s"), d, 0.0, false, 1e6)? * 1e9).round() as u64,
            None => u64::MAX,
        };
        let kind = match f.kind.as_str() {
            "encoder_jump" => {
                let k = f.counts.unwrap_or_default();
                if k.fract() != 0.0 || k == 0.0 || k.abs() > 2_147_483_647.0 {
                    return Err(c.fail(
                        &key("counts"),
                        k,
                        "must be a whole number of counts, not 0, within ±2147483647",
                    ));
                }
                FaultKind::EncoderJump { counts: k as i64 }
            }
            "encoder_frozen" => FaultKind::EncoderFrozen,
            "noise_burst" => FaultKind::NoiseBurst {
                counts: c.range(
                    &key("counts"),
                    f.counts.unwrap_or_default(),
                    0.0,
                    false,
                    1e6,
                )?,
            },
            "torque_step" => FaultKind::TorqueStep {
                value: c.range(&key("value"), f.value.unwrap_or_default(), -1e6, false, 1e6)?,
            },
            "device_error" => FaultKind::DeviceError,
            "feedback_dropped" => FaultKind::FeedbackDropped,
            "feedback_delayed" => FaultKind::FeedbackDelayed {
                delay_ns: (c.range(
                    &key("delay_ms"),
                    f.delay_ms.unwrap_or_default(),
                    0.0,
                    false,
                    1e4,
                )? * 1e6)
                    .round() as u64,
            },
            _ => FaultKind::Kill,
        };
        out.push(ScheduledFault {
            kind,
            axis: f.axis,
            at_ns,
            duration_ns,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use crate::{ConfigError, Source, load};

    fn refused(name: &str, sets: &[&str]) -> (String, String, String) {
        let source = Source::embedded(name).expect("embedded");
        let sets: Vec<String> = sets.iter().map(|s| (*s).to_owned()).collect();
        match load(&source, &sets) {
            Err(ConfigError::Invalid {
                file,
                key,
                value,
                allowed,
            }) => {
                assert_eq!(file, format!("<embedded {name}>"));
                (key, value, allowed)
            }
            Err(e) => panic!("{sets:?}: not a value error: {e}"),
            Ok(_) => panic!("{sets:?}: accepted"),
        }
    }

    #[test]
    fn the_realism_keys_are_off_by_default_and_each_takes_one_or_one_per_axis() {
        let source = Source::embedded("faraman-at2").expect("embedded");
        let ideal = load(&source, &[]).expect("loads");
        assert!(
            ideal
                .plant
                .realism
                .iter()
                .all(|r| *r == crate::AxisRealism::IDEAL)
        );
        let sets = [
            "plant.drive.command_latency_periods=2".to_owned(),
            "plant.transmission.stiffness_n_m_per_rad=[1e4, 2e4, 3e4]".to_owned(),
        ];
        let p = load(&source, &sets).expect("loads");
        for i in 0..3 {
            assert_eq!(p.plant.realism[i].command_latency, 2);
            assert_eq!(p.plant.realism[i].stiffness, 1e4 * (i + 1) as f64);
        }
        // The ripple's harmonic per motor revolution becomes a period at the joint.
        let sets = [
            "plant.drive.cogging=0.01".to_owned(),
            "plant.drive.ripple_per_rev=24".to_owned(),
        ];
        let p = load(&source, &sets).expect("loads");
        let want = std::f64::consts::TAU / (120.0 * 24.0);
        assert!((p.plant.realism[1].ripple_period - want).abs() < 1e-15);
    }

    #[test]
    fn a_bad_realism_value_is_refused_naming_the_key_the_value_and_the_range() {
        let (key, value, allowed) = refused("jtm10", &["plant.drive.command_latency_periods=1.5"]);
        assert_eq!(key, "plant.drive.command_latency_periods");
        assert_eq!(value, "1.5");
        assert!(allowed.contains("whole number from 0 to 8"), "{allowed}");
        let (key, _, allowed) = refused("jtm10", &["plant.drive.feedback_latency_periods=9"]);
        assert_eq!(key, "plant.drive.feedback_latency_periods");
        assert!(allowed.contains("0 to 8"), "{allowed}");
        let (key, value, _) = refused(
            "faraman-at2",
            &["plant.encoder.cyclic_counts=[0.1, -0.2, 0.1]"],
        );
        assert_eq!(
            (key.as_str(), value.as_str()),
            ("plant.encoder.cyclic_counts[1]", "-0.2")
        );
        let (key, _, allowed) = refused("faraman-at2", &["plant.noise_counts=[0.1, 0.2]"]);
        assert_eq!(key, "plant.noise_counts");
        assert!(allowed.contains("one per axis (3)"), "{allowed}");
        let (key, _, allowed) = refused("jtm10", &["plant.friction_spread=1.5"]);
        assert_eq!(key, "plant.friction_spread");
        assert!(allowed.contains("[0, 1)"), "{allowed}");
        let (key, _, allowed) = refused("jtm10", &["plant.transmission.stiffness_n_m_per_rad=1e4"]);
        assert_eq!(key, "plant.transmission.stiffness_n_m_per_rad");
        assert!(allowed.contains("rrr-arm"), "{allowed}");
        let (key, _, allowed) = refused("faraman-at2", &["plant.transmission.backlash_rad=1e-3"]);
        assert_eq!(key, "plant.transmission.backlash_rad");
        assert!(allowed.contains("stiffness_n_m_per_rad > 0"), "{allowed}");
        let (key, _, allowed) = refused("faraman-at2", &["plant.drive.dac_bits=12"]);
        assert_eq!(key, "plant.drive.dac_bits");
        assert!(allowed.contains("voltage"), "{allowed}");
        let (key, value, _) = refused("jtm10", &["plant.drive.dac_bits=12"]);
        assert_eq!(
            (key.as_str(), value.as_str()),
            ("plant.drive.dac_range_v", "missing")
        );
        let (key, _, allowed) = refused("faraman-at2", &["plant.drive.cogging=0.01"]);
        assert_eq!(key, "plant.drive.ripple_per_rev");
        assert!(allowed.contains("per motor revolution"), "{allowed}");
        let (key, _, allowed) = refused("jtm10", &["plant.drive.ripple_per_rev=24"]);
        assert_eq!(key, "plant.drive.ripple_per_rev");
        assert!(allowed.contains("ripple_pitch_m"), "{allowed}");
        let (key, value, _) = refused("jtm10", &["plant.drive.current_bandwidth_hz=-5"]);
        assert_eq!(
            (key.as_str(), value.as_str()),
            ("plant.drive.current_bandwidth_hz", "-5")
        );
    }

    #[test]
    fn an_unknown_realism_key_is_refused_by_name() {
        let source = Source::embedded("jtm10").expect("embedded");
        let err =
            load(&source, &["plant.drive.latency_periods=1".to_owned()]).expect_err("unknown key");
        assert!(err.to_string().contains("latency_periods"), "{err}");
    }
}
