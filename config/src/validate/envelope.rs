//! The motion envelope of every axis: its keys in `[[controller.joint]]`, the defaults
//! derived from the trajectory and the drive, and the start-up check that the built-in
//! trajectory and the initial position fit inside it.

use hal::MAX_AXES;

use super::Check;
use crate::raw::RawController;
use crate::{AxisEnvelope, AxisKind, ConfigError, DriveParams, TrajectoryKind, TrajectoryParams};

/// Peak |velocity| and |acceleration| of the built-in trajectory (eq. 21, 26, 32):
/// A·ω and A·ω² for a sine; A·ω and 3·A·ω² for the ramped sine
/// (θ'' = A·ω²·(2·e^(−ωt)·cos ωt − sin ωt)).
fn trajectory_peaks(t: &TrajectoryParams) -> (f64, f64) {
    let v = t.amplitude * t.omega_rad_s;
    let a = t.amplitude * t.omega_rad_s * t.omega_rad_s;
    match t.kind {
        TrajectoryKind::Sine => (v, a),
        TrajectoryKind::RampedSine => (v, 3.0 * a),
    }
}

pub(super) fn envelope(
    c: &Check<'_>,
    raw: &RawController,
    trajectory: &TrajectoryParams,
    drive: &DriveParams,
    period_s: f64,
    initial_position: &[f64; MAX_AXES],
) -> Result<[AxisEnvelope; MAX_AXES], ConfigError> {
    let mut out = [AxisEnvelope::OPEN; MAX_AXES];
    let (v_peak, a_peak) = trajectory_peaks(trajectory);
    for (i, g) in raw.joint.iter().enumerate().take(drive.axes) {
        let key = |k: &str| format!("controller.joint[{i}].{k}");
        let home = trajectory.home[i];
        let a = trajectory.amplitude;
        let min = match g.position_min {
            Some(v) => c.range(&key("position_min"), v, -1e3, true, 1e3)?,
            None => home - 2.0 * a,
        };
        let max = match g.position_max {
            Some(v) => c.range(&key("position_max"), v, -1e3, true, 1e3)?,
            None => home + 2.0 * a,
        };
        if min >= max {
            return Err(c.fail(
                &key("position_max"),
                max,
                &format!("must be above position_min = {min}"),
            ));
        }
        let velocity_max = match g.velocity_max {
            Some(v) => c.positive(&key("velocity_max"), v)?,
            None => 2.0 * v_peak,
        };
        let acceleration_max = match g.acceleration_max {
            Some(v) => c.positive(&key("acceleration_max"), v)?,
            None => 2.0 * a_peak,
        };
        let following_error_max = match g.following_error_max {
            Some(v) => c.positive(&key("following_error_max"), v)?,
            None => match drive.axis[i].kind {
                AxisKind::Rotary => 0.05,
                AxisKind::Linear => 0.005,
            },
        };
        let limit = drive.axis[i].command_limit;
        let command_slew_per_s = match g.command_slew_per_s {
            Some(v) => c.positive(&key("command_slew_per_s"), v)?,
            // TDC's command moves by large steps where the friction reverses and with
            // sensor noise (M̄ times an acceleration differenced twice from counts): a
            // default that bound would stop healthy runs. Any step within the range.
            None => 2.0 * limit / period_s,
        };
        let resolution = drive.axis[i].encoder.resolution();
        let feedback_step_max = match g.feedback_step_max {
            Some(v) => c.positive(&key("feedback_step_max"), v)?,
            None => 2.0 * velocity_max * period_s + 16.0 * resolution,
        };
        if feedback_step_max < 2.0 * resolution {
            return Err(c.fail(
                &key("feedback_step_max"),
                feedback_step_max,
                &format!("must be at least two encoder counts ({})", 2.0 * resolution),
            ));
        }
        let path_tolerance = match g.path_tolerance {
            Some(v) => c.positive(&key("path_tolerance"), v)?,
            None => following_error_max / 2.0,
        };
        let goal_tolerance = match g.goal_tolerance {
            Some(v) => c.positive(&key("goal_tolerance"), v)?,
            None => following_error_max / 10.0,
        };
        // The built-in trajectory and the start must fit: refused now, not tripped later.
        if home - a < min || home + a > max {
            return Err(c.fail(
                &key(if home - a < min {
                    "position_min"
                } else {
                    "position_max"
                }),
                if home - a < min { min } else { max },
                &format!(
                    "the trajectory moves over [{}, {}]: the soft limits must contain it",
                    home - a,
                    home + a
                ),
            ));
        }
        let x0 = initial_position[i];
        if x0 < min || x0 > max {
            return Err(c.fail(
                &format!("plant.initial_position[{i}]"),
                x0,
                &format!("must lie within the soft limits [{min}, {max}]"),
            ));
        }
        if v_peak > velocity_max {
            return Err(c.fail(
                &key("velocity_max"),
                velocity_max,
                &format!("the trajectory needs {v_peak}: must be at least that"),
            ));
        }
        if a_peak > acceleration_max {
            return Err(c.fail(
                &key("acceleration_max"),
                acceleration_max,
                &format!("the trajectory needs {a_peak}: must be at least that"),
            ));
        }
        out[i] = AxisEnvelope {
            position_min: min,
            position_max: max,
            velocity_max,
            acceleration_max,
            following_error_max,
            command_slew_per_s,
            feedback_step_max,
            path_tolerance,
            goal_tolerance,
        };
    }
    Ok(out)
}
