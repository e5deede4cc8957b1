//! The configuration both ends must agree on, and how a disagreement is told.
//!
//! The controller sends its [`DriveConfig`] in a
//! [`SessionRequest`](crate::SessionRequest); the drive compares it with its own
//! ([`differences`]), answers with its own configuration and identity, and starts a
//! session only if nothing differs. The controller compares again on its side, so
//! that a drive that accepts anything is still caught. Field names are the preset's
//! keys, values in the preset's units.

use crate::message::{
    AxisConfig, CommandMode, DriveConfig, ENCODER_LINEAR, ENCODER_ROTARY, MAX_AXES,
    PROTOCOL_VERSION, fixed_str,
};

/// One field on which two configurations differ.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Difference {
    /// The preset key (`drive.axis[0].encoder_lines`).
    pub field: String,
    /// The value at this end.
    pub ours: String,
    /// The value at the other end.
    pub theirs: String,
}

fn mode_name(raw: u32) -> String {
    CommandMode::from_raw(raw).map_or_else(|| format!("unknown mode {raw}"), |m| m.name().into())
}

fn encoder_name(raw: u32) -> String {
    match raw {
        ENCODER_ROTARY => "rotary".into(),
        ENCODER_LINEAR => "linear".into(),
        _ => format!("unknown encoder {raw}"),
    }
}

/// Every field on which `ours` and `theirs` differ, ours first. The digest is reported
/// only when nothing else differs (it then covers what the fields do not show).
pub fn differences(ours: &DriveConfig, theirs: &DriveConfig) -> Vec<Difference> {
    let mut out = Vec::new();
    let mut diff = |field: String, a: String, b: String| {
        if a != b {
            out.push(Difference {
                field,
                ours: a,
                theirs: b,
            });
        }
    };
    diff(
        "protocol version".into(),
        ours.protocol.to_string(),
        theirs.protocol.to_string(),
    );
    diff(
        "controller.period_s".into(),
        (ours.period_ns as f64 * 1e-9).to_string(),
        (theirs.period_ns as f64 * 1e-9).to_string(),
    );
    diff(
        "drive.mode".into(),
        mode_name(ours.mode),
        mode_name(theirs.mode),
    );
    diff(
        "drive.enable_timeout_ms".into(),
        ours.enable_timeout_ms.to_string(),
        theirs.enable_timeout_ms.to_string(),
    );
    diff(
        "number of drive axes".into(),
        ours.axes.to_string(),
        theirs.axes.to_string(),
    );
    let n = (ours.axes.min(theirs.axes) as usize).min(MAX_AXES);
    for i in 0..n {
        let (a, b) = (&ours.axis[i], &theirs.axis[i]);
        let key = |k: &str| format!("drive.axis[{i}].{k}");
        diff(
            key("name"),
            format!("{:?}", a.name()),
            format!("{:?}", fixed_str(&b.name)),
        );
        diff(
            key("encoder"),
            encoder_name(a.encoder),
            encoder_name(b.encoder),
        );
        axis_numbers(a, b, &mut |k, x, y| diff(key(k), x, y));
    }
    if out.is_empty() && ours.digest != theirs.digest {
        out.push(Difference {
            field: "preset digest (the drive-relevant part of the preset)".into(),
            ours: format!("{:016x}", ours.digest),
            theirs: format!("{:016x}", theirs.digest),
        });
    }
    out
}

fn axis_numbers(a: &AxisConfig, b: &AxisConfig, diff: &mut dyn FnMut(&str, String, String)) {
    diff(
        "encoder_lines",
        a.encoder_lines.to_string(),
        b.encoder_lines.to_string(),
    );
    diff(
        "counts per encoder line (quadrature)",
        a.quadrature.to_string(),
        b.quadrature.to_string(),
    );
    diff(
        "gear_ratio",
        a.gear_ratio.to_string(),
        b.gear_ratio.to_string(),
    );
    diff(
        "encoder_resolution_m",
        a.resolution_m.to_string(),
        b.resolution_m.to_string(),
    );
    diff("encoder_sign", a.sign.to_string(), b.sign.to_string());
    diff("encoder_offset", a.offset.to_string(), b.offset.to_string());
    diff(
        "counter_bits",
        a.counter_bits.to_string(),
        b.counter_bits.to_string(),
    );
    diff(
        "command_limit",
        a.command_limit.to_string(),
        b.command_limit.to_string(),
    );
}

/// `"{peer} has {field} = {theirs}, {us} {ours}"`, one clause per difference, joined
/// by `; `. For example `drive on prefix lab1 has drive.axis[0].encoder_lines = 1024,
/// this controller 2048`.
pub fn describe(peer: &str, us: &str, diffs: &[Difference]) -> String {
    diffs
        .iter()
        .map(|d| format!("{peer} has {} = {}, {us} {}", d.field, d.theirs, d.ours))
        .collect::<Vec<_>>()
        .join("; ")
}

/// What is wrong with a drive configuration, found before anything is served.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("drive configuration: {field} = {value}: {allowed}")]
pub struct ConfigInvalid {
    pub field: String,
    pub value: String,
    pub allowed: &'static str,
}

/// The longest enable an agreement may allow, ms.
pub const MAX_ENABLE_TIMEOUT_MS: u32 = 60_000;

/// Checks a configuration an end is about to serve or request (both ends' own
/// configurations come from validated presets; this guards the API for other callers).
pub fn validate(config: &DriveConfig) -> Result<(), ConfigInvalid> {
    let bad = |field: String, value: String, allowed: &'static str| {
        Err(ConfigInvalid {
            field,
            value,
            allowed,
        })
    };
    if config.protocol != PROTOCOL_VERSION {
        return bad(
            "protocol version".into(),
            config.protocol.to_string(),
            "must be this library's PROTOCOL_VERSION",
        );
    }
    if !(1..=MAX_AXES as u32).contains(&config.axes) {
        return bad(
            "number of drive axes".into(),
            config.axes.to_string(),
            "must be 1 to 6",
        );
    }
    if config.mode().is_none() {
        return bad("drive.mode".into(), config.mode.to_string(), "unknown mode");
    }
    if !(1..=MAX_ENABLE_TIMEOUT_MS).contains(&config.enable_timeout_ms) {
        return bad(
            "drive.enable_timeout_ms".into(),
            config.enable_timeout_ms.to_string(),
            "must be 1 to 60000 ms",
        );
    }
    if !(10_000..=1_000_000_000).contains(&config.period_ns) {
        return bad(
            "controller.period_s".into(),
            (config.period_ns as f64 * 1e-9).to_string(),
            "must be 10 µs to 1 s",
        );
    }
    for (i, a) in config.axes().iter().enumerate() {
        let key = |k: &str| format!("drive.axis[{i}].{k}");
        match a.encoder {
            ENCODER_ROTARY => {
                if a.encoder_lines == 0 {
                    return bad(key("encoder_lines"), "0".into(), "must be positive");
                }
                if !matches!(a.quadrature, 1 | 2 | 4) {
                    return bad(
                        key("quadrature"),
                        a.quadrature.to_string(),
                        "must be 1, 2 or 4",
                    );
                }
                if !(a.gear_ratio.is_finite() && a.gear_ratio > 0.0) {
                    return bad(
                        key("gear_ratio"),
                        a.gear_ratio.to_string(),
                        "must be positive and finite",
                    );
                }
            }
            ENCODER_LINEAR => {
                if !(a.resolution_m.is_finite() && a.resolution_m > 0.0) {
                    return bad(
                        key("encoder_resolution_m"),
                        a.resolution_m.to_string(),
                        "must be positive and finite",
                    );
                }
            }
            other => {
                return bad(
                    key("encoder"),
                    other.to_string(),
                    "rotary (1) or linear (2)",
                );
            }
        }
        if a.sign != 1.0 && a.sign != -1.0 {
            return bad(key("encoder_sign"), a.sign.to_string(), "must be 1 or -1");
        }
        if !a.offset.is_finite() {
            return bad(
                key("encoder_offset"),
                a.offset.to_string(),
                "must be finite",
            );
        }
        if !(2..=32).contains(&a.counter_bits) {
            return bad(
                key("counter_bits"),
                a.counter_bits.to_string(),
                "must be 2 to 32",
            );
        }
        if !(a.command_limit.is_finite() && a.command_limit > 0.0) {
            return bad(
                key("command_limit"),
                a.command_limit.to_string(),
                "must be positive and finite",
            );
        }
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::message::fixed_bytes;

    /// A valid one-axis rotary configuration (the 1-DOF arm's).
    pub(crate) fn rotary(axes: usize) -> DriveConfig {
        let mut axis = [AxisConfig::ZERO; MAX_AXES];
        for (i, a) in axis.iter_mut().enumerate().take(axes) {
            *a = AxisConfig {
                name: fixed_bytes(&format!("joint{}", i + 1)),
                encoder: ENCODER_ROTARY,
                encoder_lines: 2048,
                quadrature: 4,
                counter_bits: 32,
                gear_ratio: 120.0,
                resolution_m: 0.0,
                sign: 1.0,
                offset: 0.0,
                command_limit: 100.0,
            };
        }
        DriveConfig {
            protocol: PROTOCOL_VERSION,
            axes: axes as u32,
            mode: CommandMode::Torque as u32,
            enable_timeout_ms: 100,
            period_ns: 1_000_000,
            digest: 7,
            axis,
        }
    }

    #[test]
    fn each_field_is_named_with_both_values() {
        let ours = rotary(2);
        assert_eq!(validate(&ours), Ok(()));
        assert!(differences(&ours, &ours).is_empty());
        type Case = (
            &'static str,
            fn(&mut DriveConfig),
            &'static str,
            &'static str,
        );
        let cases: [Case; 9] = [
            (
                "drive.axis[0].encoder_lines",
                |c| c.axis[0].encoder_lines = 1024,
                "2048",
                "1024",
            ),
            (
                "drive.axis[1].gear_ratio",
                |c| c.axis[1].gear_ratio = 100.0,
                "120",
                "100",
            ),
            (
                "drive.axis[0].encoder_sign",
                |c| c.axis[0].sign = -1.0,
                "1",
                "-1",
            ),
            (
                "drive.axis[1].counter_bits",
                |c| c.axis[1].counter_bits = 16,
                "32",
                "16",
            ),
            (
                "controller.period_s",
                |c| c.period_ns = 2_000_000,
                "0.001",
                "0.002",
            ),
            (
                "drive.axis[0].command_limit",
                |c| c.axis[0].command_limit = 5.0,
                "100",
                "5",
            ),
            (
                "drive.mode",
                |c| c.mode = CommandMode::Voltage as u32,
                "torque",
                "voltage",
            ),
            ("number of drive axes", |c| c.axes = 3, "2", "3"),
            (
                "drive.enable_timeout_ms",
                |c| c.enable_timeout_ms = 500,
                "100",
                "500",
            ),
        ];
        for (field, change, a, b) in cases {
            let mut theirs = ours;
            change(&mut theirs);
            let d = differences(&ours, &theirs);
            assert_eq!(d.len(), 1, "{field}: {d:?}");
            assert_eq!(d[0].field, field);
            assert_eq!((d[0].ours.as_str(), d[0].theirs.as_str()), (a, b));
        }
        let mut theirs = ours;
        theirs.axis[0].encoder_lines = 1024;
        assert_eq!(
            describe(
                "drive on prefix lab1",
                "this controller",
                &differences(&ours, &theirs)
            ),
            "drive on prefix lab1 has drive.axis[0].encoder_lines = 1024, this controller 2048"
        );
    }

    #[test]
    fn the_digest_speaks_only_when_the_fields_agree() {
        let ours = rotary(1);
        let mut theirs = ours;
        theirs.digest = 8;
        let d = differences(&ours, &theirs);
        assert_eq!(d.len(), 1);
        assert!(d[0].field.starts_with("preset digest"), "{d:?}");
        theirs.axis[0].offset = 0.5;
        let d = differences(&ours, &theirs);
        assert_eq!(d.len(), 1);
        assert_eq!(d[0].field, "drive.axis[0].encoder_offset");
    }

    #[test]
    fn validation_names_the_bad_field() {
        let mut c = rotary(1);
        c.axis[0].counter_bits = 40;
        let e = validate(&c).expect_err("40 bits");
        assert_eq!(e.field, "drive.axis[0].counter_bits");
        let mut c = rotary(1);
        c.enable_timeout_ms = 0;
        assert_eq!(
            validate(&c).expect_err("no time to enable").field,
            "drive.enable_timeout_ms"
        );
        let mut c = rotary(1);
        c.axes = 0;
        assert_eq!(
            validate(&c).expect_err("0 axes").field,
            "number of drive axes"
        );
        let mut c = rotary(1);
        c.period_ns = 0;
        assert_eq!(
            validate(&c).expect_err("period").field,
            "controller.period_s"
        );
    }
}
