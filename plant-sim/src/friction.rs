//! Dry and viscous friction integrated implicitly, so that stiction really sticks.
//!
//! Coulomb friction is set-valued at zero velocity: any force up to the breakaway level
//! holds the joint still. An explicit integrator of `F_c·sign(v)` chatters around zero
//! and never sticks; this module instead solves the implicit (Moreau) step
//!
//! ```text
//!     v⁺ = v_free − c·Sgn(v⁺),   c = h·F / (m·a)
//! ```
//!
//! exactly: the joint stops (v⁺ = 0) whenever the friction the step can supply covers the
//! free velocity, and otherwise slips with the friction opposing it. While stopped the
//! level is the stiction (breakaway) force; while slipping it is the Coulomb level plus
//! an optional Stribeck bump, `F_c + (F_s − F_c)·exp(−(v/v_s)²)`. Viscous friction enters
//! implicitly through `a = 1 + h·b/m`.

use config::FrictionParams;

/// The dry-friction level at the current velocity (at the previous step's end).
pub fn level(f: &FrictionParams, v: f64) -> f64 {
    if v == 0.0 {
        f.stiction
    } else if f.stribeck_velocity > 0.0 {
        let r = v / f.stribeck_velocity;
        f.coulomb + (f.stiction - f.coulomb) * (-(r * r)).exp()
    } else {
        f.coulomb
    }
}

/// Solves `v⁺ = v_free − cap·Sgn(v⁺)` for `cap ≥ 0`: the velocity after a step in which
/// dry friction can remove at most `cap` of velocity.
pub fn project(v_free: f64, cap: f64) -> f64 {
    if v_free.abs() <= cap {
        0.0
    } else {
        v_free - cap.copysign(v_free)
    }
}

/// One semi-implicit Euler step of `m·v̇ = f − b·v − F_dry`, returning the new velocity.
/// `f` holds every other force (input, gravity, coupling).
pub fn step_velocity(f: &FrictionParams, m: f64, v: f64, force: f64, h: f64) -> f64 {
    let a = 1.0 + h * f.viscous / m;
    let v_free = (v + h * force / m) / a;
    project(v_free, h * level(f, v) / (m * a))
}

#[cfg(test)]
mod tests {
    use super::*;

    const F: FrictionParams = FrictionParams {
        coulomb: 5.0,
        stiction: 6.0,
        viscous: 0.0,
        stribeck_velocity: 0.0,
    };

    #[test]
    fn a_stuck_joint_stays_stuck_below_breakaway() {
        // 5.9 N·m against 6 N·m of stiction: not one step may move.
        let mut v = 0.0;
        let mut x = 0.0;
        for _ in 0..100_000 {
            v = step_velocity(&F, 1.0, v, 5.9, 1e-5);
            x += 1e-5 * v;
        }
        assert_eq!(v, 0.0);
        assert_eq!(x, 0.0);
    }

    #[test]
    fn above_breakaway_it_slips_with_the_coulomb_level() {
        let (mut v, h) = (0.0, 1e-5);
        for _ in 0..100_000 {
            v = step_velocity(&F, 1.0, v, 6.1, h);
        }
        // After breakaway the net force is 6.1 − 5 = 1.1 N·m for 1 s (less one step).
        assert!((v - 1.1).abs() < 1e-3, "{v}");
    }

    #[test]
    fn a_sliding_joint_stops_without_chatter() {
        // Coasting at 1 rad/s with no input: it must decelerate at F_c/m, stop at 0.2 s
        // and then stay exactly at zero (an explicit scheme would flip sign every step).
        let (mut v, h) = (1.0, 1e-5);
        let mut sign_changes = 0;
        for _ in 0..50_000 {
            let next = step_velocity(&F, 1.0, v, 0.0, h);
            if next * v < 0.0 {
                sign_changes += 1;
            }
            v = next;
        }
        assert_eq!(v, 0.0);
        assert_eq!(sign_changes, 0);
    }
}
