//! Stage two: every value checked, then frozen into `Copy` runtime parameters.

use hal::{CommandMode, EncoderSpec, MAX_AXES};

use crate::raw::{RawFriction, RawPreset};
use crate::{
    AxisKind, AxisParams, ConfigError, ControllerParams, DriveParams, FrictionParams, JointGains,
    LawKind, PlantModel, PlantParams, Preset, TrajectoryKind, TrajectoryParams, fixed_name,
};

struct Check<'a> {
    file: &'a str,
}

impl Check<'_> {
    fn fail(&self, key: &str, value: impl std::fmt::Display, allowed: &str) -> ConfigError {
        ConfigError::Invalid {
            file: self.file.to_owned(),
            key: key.to_owned(),
            value: value.to_string(),
            allowed: allowed.to_owned(),
        }
    }

    /// A finite number in `(lo, hi)` (open) or `[lo, hi)` when `lo_inclusive`.
    fn range(
        &self,
        key: &str,
        v: f64,
        lo: f64,
        lo_inclusive: bool,
        hi: f64,
    ) -> Result<f64, ConfigError> {
        let above = if lo_inclusive { v >= lo } else { v > lo };
        if v.is_finite() && above && v < hi {
            return Ok(v);
        }
        let lb = if lo_inclusive { "[" } else { "(" };
        let allowed = if hi.is_finite() {
            format!("must be a finite number in {lb}{lo}, {hi})")
        } else if lo_inclusive {
            format!("must be a finite number ≥ {lo}")
        } else {
            format!("must be a finite number > {lo}")
        };
        Err(self.fail(key, v, &allowed))
    }

    fn positive(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        self.range(key, v, 0.0, false, f64::INFINITY)
    }

    fn non_negative(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        self.range(key, v, 0.0, true, f64::INFINITY)
    }
}

/// Checks a raw preset and turns it into runtime parameters.
pub fn validate(raw: &RawPreset, file: &str) -> Result<Preset, ConfigError> {
    let c = Check { file };
    if raw.name.is_empty() || raw.name.len() > 32 {
        return Err(c.fail("name", format!("{:?}", raw.name), "must be 1 to 32 bytes"));
    }

    // Drive.
    let mode = match raw.drive.mode.as_str() {
        "voltage" => CommandMode::Voltage,
        "torque" => CommandMode::Torque,
        other => {
            return Err(c.fail(
                "drive.mode",
                format!("{other:?}"),
                "one of \"voltage\", \"torque\"",
            ));
        }
    };
    let axes = raw.drive.axis.len();
    if axes == 0 || axes > MAX_AXES {
        return Err(c.fail(
            "drive.axis",
            format!("{axes} axes"),
            &format!("1 to {MAX_AXES} [[drive.axis]] tables"),
        ));
    }
    let mut axis = [AxisParams {
        name: [0; 16],
        kind: AxisKind::Rotary,
        encoder: EncoderSpec::linear(1.0),
        command_limit: 0.0,
        wire: hal::AxisConfig::ZERO,
    }; MAX_AXES];
    for (i, a) in raw.drive.axis.iter().enumerate() {
        let key = |k: &str| format!("drive.axis[{i}].{k}");
        if a.name.is_empty() || a.name.len() > 16 {
            return Err(c.fail(
                &key("name"),
                format!("{:?}", a.name),
                "must be 1 to 16 bytes",
            ));
        }
        let (kind, mut encoder) = match a.encoder.as_str() {
            "rotary" => {
                let lines = a.encoder_lines.ok_or_else(|| {
                    c.fail(
                        &key("encoder_lines"),
                        "missing",
                        "required for a rotary encoder: lines per motor revolution, 1 to 2^20",
                    )
                })?;
                if lines == 0 || lines > 1 << 20 {
                    return Err(c.fail(&key("encoder_lines"), lines, "must be 1 to 2^20"));
                }
                let gear = a.gear_ratio.ok_or_else(|| {
                    c.fail(
                        &key("gear_ratio"),
                        "missing",
                        "required for a rotary encoder: a finite number in [1, 10000)",
                    )
                })?;
                let gear = c.range(&key("gear_ratio"), gear, 1.0, true, 10_000.0)?;
                if a.encoder_resolution_m.is_some() {
                    return Err(c.fail(
                        &key("encoder_resolution_m"),
                        a.encoder_resolution_m.unwrap_or_default(),
                        "only for a linear encoder",
                    ));
                }
                (AxisKind::Rotary, EncoderSpec::rotary(lines, gear))
            }
            "linear" => {
                let res = a.encoder_resolution_m.ok_or_else(|| {
                    c.fail(
                        &key("encoder_resolution_m"),
                        "missing",
                        "required for a linear encoder: metres per count in (0, 0.001)",
                    )
                })?;
                let res = c.range(&key("encoder_resolution_m"), res, 0.0, false, 1e-3)?;
                if a.encoder_lines.is_some() || a.gear_ratio.is_some() {
                    return Err(c.fail(
                        &key("encoder_lines"),
                        "set",
                        "encoder_lines and gear_ratio are only for a rotary encoder",
                    ));
                }
                (AxisKind::Linear, EncoderSpec::linear(res))
            }
            other => {
                return Err(c.fail(
                    &key("encoder"),
                    format!("{other:?}"),
                    "one of \"rotary\", \"linear\"",
                ));
            }
        };
        if a.encoder_sign != 1.0 && a.encoder_sign != -1.0 {
            return Err(c.fail(&key("encoder_sign"), a.encoder_sign, "must be 1 or -1"));
        }
        encoder.sign = a.encoder_sign;
        encoder.offset = c.range(&key("encoder_offset"), a.encoder_offset, -1e3, true, 1e3)?;
        if !(8..=32).contains(&a.counter_bits) {
            return Err(c.fail(&key("counter_bits"), a.counter_bits, "must be 8 to 32"));
        }
        encoder.counter_bits = a.counter_bits;
        let command_limit = c.positive(&key("command_limit"), a.command_limit)?;
        let rotary = kind == AxisKind::Rotary;
        let wire = hal::AxisConfig {
            name: fixed_name(&a.name),
            encoder: if rotary {
                hal::message::ENCODER_ROTARY
            } else {
                hal::message::ENCODER_LINEAR
            },
            encoder_lines: if rotary {
                a.encoder_lines.unwrap_or(0)
            } else {
                0
            },
            quadrature: if rotary { 4 } else { 0 },
            counter_bits: encoder.counter_bits,
            gear_ratio: if rotary {
                a.gear_ratio.unwrap_or(0.0)
            } else {
                0.0
            },
            resolution_m: if rotary {
                0.0
            } else {
                a.encoder_resolution_m.unwrap_or(0.0)
            },
            sign: encoder.sign,
            offset: encoder.offset,
            command_limit,
        };
        axis[i] = AxisParams {
            name: fixed_name(&a.name),
            kind,
            encoder: wire.encoder_spec(),
            command_limit,
            wire,
        };
    }
    for (i, a) in axis[..axes].iter().enumerate() {
        if axis[..i].iter().any(|b| b.name == a.name) {
            return Err(c.fail(
                &format!("drive.axis[{i}].name"),
                format!("{:?}", a.name()),
                "axis names must be unique",
            ));
        }
    }
    let drive = DriveParams { mode, axes, axis };

    // Plant (before the controller: M̄ is checked against the plant's inertia).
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
            expect_axes(&c, "plant.model", "pendulum", axes, 1)?;
            expect_mode(&c, "pendulum", mode, CommandMode::Torque)?;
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
            expect_axes(&c, "plant.model", "jtm10", axes, 1)?;
            expect_mode(&c, "jtm10", mode, CommandMode::Voltage)?;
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
        "rrr-arm" => rrr_arm(&c, raw, mode, &axis[..axes])?,
        other => {
            return Err(c.fail(
                "plant.model",
                format!("{other:?}"),
                "one of \"pendulum\", \"jtm10\", \"rrr-arm\"",
            ));
        }
    };
    let period_s = c.range(
        "controller.period_s",
        raw.controller.period_s,
        1e-5,
        true,
        1.0,
    )?;
    let duration_s = c.range(
        "controller.duration_s",
        raw.controller.duration_s,
        period_s,
        true,
        1e6,
    )?;
    let evaluate_from_s = c
        .range(
            "controller.evaluate_from_s",
            raw.controller.evaluate_from_s,
            0.0,
            true,
            duration_s,
        )
        .map_err(|_| {
            c.fail(
                "controller.evaluate_from_s",
                raw.controller.evaluate_from_s,
                &format!("must be in [0, duration_s = {duration_s})"),
            )
        })?;
    let substep_s = c.range("plant.substep_s", p.substep_s, 1e-7, true, period_s + 1e-15)?;
    let ratio = period_s / substep_s;
    if (ratio - ratio.round()).abs() > 1e-6 {
        return Err(c.fail(
            "plant.substep_s",
            substep_s,
            &format!("must divide controller.period_s = {period_s} into a whole number of steps"),
        ));
    }
    let noise_counts = c.range("plant.noise_counts", p.noise_counts, 0.0, true, 1e6)?;
    if p.friction.len() != axes {
        return Err(c.fail(
            "plant.friction",
            format!("{} tables", p.friction.len()),
            &format!("one [[plant.friction]] table per axis ({axes})"),
        ));
    }
    let mut friction = [FrictionParams::NONE; MAX_AXES];
    for (i, f) in p.friction.iter().enumerate() {
        friction[i] = friction_params(&c, i, f)?;
    }

    // Trajectory.
    let t = &raw.trajectory;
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
    if axis[..axes].iter().any(|a| a.kind != axis[0].kind) {
        return Err(c.fail(
            "drive.axis",
            "mixed rotary and linear",
            "all axes of one preset must be of one kind",
        ));
    }
    let home = per_axis(
        &c,
        "trajectory.home",
        t.home.as_deref(),
        axes,
        [0.0; MAX_AXES],
    )?;
    let initial_position = per_axis(
        &c,
        "plant.initial_position",
        p.initial_position.as_deref(),
        axes,
        home,
    )?;

    // Controller.
    let law = LawKind::parse(&raw.controller.law).ok_or_else(|| {
        c.fail(
            "controller.law",
            format!("{:?}", raw.controller.law),
            LawKind::ALLOWED,
        )
    })?;
    let lowpass_cutoff_rad_s = match raw.controller.lowpass_cutoff_rad_s {
        None => None,
        Some(v) => Some(c.positive("controller.lowpass_cutoff_rad_s", v)?),
    };
    if raw.controller.joint.len() != axes {
        return Err(c.fail(
            "controller.joint",
            format!("{} tables", raw.controller.joint.len()),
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
    }; MAX_AXES];
    for (i, g) in raw.controller.joint.iter().enumerate() {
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
        if law == LawKind::Tdcge && k_ge == 0.0 {
            return Err(c.fail(
                &key("k_ge_per_s"),
                k_ge,
                &format!("law tdcge needs k_ge_per_s in (0, {})", 1.0 / period_s),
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
        };
    }

    Ok(Preset {
        name: fixed_name(&raw.name),
        drive,
        controller: ControllerParams {
            period_s,
            duration_s,
            evaluate_from_s,
            law,
            lowpass_cutoff_rad_s,
            joint,
        },
        trajectory: TrajectoryParams {
            kind,
            omega_rad_s,
            amplitude,
            home,
        },
        plant: PlantParams {
            model,
            substep_s,
            seed: p.seed,
            noise_counts,
            initial_position,
            friction,
            inject: match &p.inject {
                None => None,
                Some(i) => {
                    if i.read_fail_axis >= axes {
                        return Err(c.fail(
                            "plant.inject.read_fail_axis",
                            i.read_fail_axis,
                            &format!("must be an axis index, 0 to {}", axes - 1),
                        ));
                    }
                    Some(crate::Injection {
                        read_fail_axis: i.read_fail_axis,
                        read_fail_at_s: c
                            .non_negative("plant.inject.read_fail_at_s", i.read_fail_at_s)?,
                    })
                }
            },
        },
        runtime: crate::runtime::validate(&raw.runtime, file)?,
    })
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

fn per_axis(
    c: &Check<'_>,
    key: &str,
    v: Option<&[f64]>,
    axes: usize,
    default: [f64; MAX_AXES],
) -> Result<[f64; MAX_AXES], ConfigError> {
    let Some(v) = v else { return Ok(default) };
    if v.len() != axes {
        return Err(c.fail(
            key,
            format!("{v:?}"),
            &format!("one value per axis ({axes})"),
        ));
    }
    let mut out = [0.0; MAX_AXES];
    for (i, x) in v.iter().enumerate() {
        out[i] = c.range(&format!("{key}[{i}]"), *x, -1e3, true, 1e3)?;
    }
    Ok(out)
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

/// A number as people write it: six decimals at most, no binary noise.
fn round6(x: f64) -> f64 {
    (x * 1e6).round() / 1e6
}
