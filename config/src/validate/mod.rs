//! Stage two: every value checked, then frozen into `Copy` runtime parameters.

mod controller;
mod drive;
mod envelope;
mod ethercat;
mod plant;

use hal::MAX_AXES;

use crate::raw::RawPreset;
use crate::{ConfigError, Preset, fixed_name};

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
    // The parts run in this order, which decides the error reported when a preset has
    // several: the first one found.
    let c = Check { file };
    if raw.name.is_empty() || raw.name.len() > 32 {
        return Err(c.fail("name", format!("{:?}", raw.name), "must be 1 to 32 bytes"));
    }

    // Drive.
    let drive = drive::drive(&c, &raw.drive)?;
    let axes = drive.axes;

    // Plant (before the controller: M̄ is checked against the plant's inertia).
    let model = plant::model(&c, raw, &drive)?;
    let timing = controller::timing(&c, &raw.controller)?;
    let stepping = plant::stepping(&c, &raw.plant, timing.period_s, axes)?;

    // Trajectory.
    let trajectory = controller::trajectory(&c, &raw.trajectory, &drive)?;
    let initial_position = plant::initial_position(&c, &raw.plant, axes, trajectory.home)?;

    // Controller.
    let mut controller = controller::controller(&c, &raw.controller, timing, &model, &drive)?;
    controller.envelope = envelope::envelope(
        &c,
        &raw.controller,
        &trajectory,
        &drive,
        timing.period_s,
        &initial_position,
    )?;
    controller::arm_bound(&c, &controller, &model)?;

    Ok(Preset {
        name: fixed_name(&raw.name),
        drive,
        controller,
        trajectory,
        plant: plant::params(
            &c,
            &raw.plant,
            model,
            stepping,
            initial_position,
            &drive,
            timing.period_s,
        )?,
        runtime: crate::runtime::validate(&raw.runtime, file)?,
        ethercat: raw
            .ethercat
            .as_ref()
            .map(|e| ethercat::ethercat(&c, e, &drive, &raw.drive, timing.period_s))
            .transpose()?,
    })
}

/// One value per axis (a position, rad or m), or `default` when the key is absent.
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
