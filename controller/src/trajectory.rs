//! Reference trajectories of the paper with exact derivatives.
//!
//! - eq. (21): θd = A·sin(ωt);
//! - eq. (26) and (32): θd = A·(1 − e^(−ωt))·sin(ωt), which starts at rest.
//!
//! Each joint moves about its own home position.

use config::{TrajectoryKind, TrajectoryParams};
use hal::MAX_AXES;

use crate::law::Reference;

#[derive(Debug, Clone, Copy)]
pub struct Trajectory {
    params: TrajectoryParams,
    axes: usize,
}

impl Trajectory {
    pub fn new(params: TrajectoryParams, axes: usize) -> Self {
        Self { params, axes }
    }

    /// Position, velocity and acceleration of one joint at `t`, without its home.
    pub fn scalar(&self, t: f64) -> (f64, f64, f64) {
        let TrajectoryParams {
            kind,
            omega_rad_s: w,
            amplitude: a,
            ..
        } = self.params;
        let (s, c) = (w * t).sin_cos();
        match kind {
            TrajectoryKind::Sine => (a * s, a * w * c, -a * w * w * s),
            TrajectoryKind::RampedSine => {
                let decay = (-w * t).exp();
                let (g, g1, g2) = (1.0 - decay, w * decay, -w * w * decay);
                let (h, h1, h2) = (s, w * c, -w * w * s);
                (
                    a * g * h,
                    a * (g1 * h + g * h1),
                    a * (g2 * h + 2.0 * g1 * h1 + g * h2),
                )
            }
        }
    }

    /// The reference of every joint at `t`.
    pub fn at(&self, t: f64) -> Reference {
        let (p, v, a) = self.scalar(t);
        let mut r = Reference::default();
        for i in 0..self.axes.min(MAX_AXES) {
            r.pos[i] = self.params.home[i] + p;
            r.vel[i] = v;
            r.acc[i] = a;
        }
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check_derivatives(kind: TrajectoryKind) {
        let tr = Trajectory::new(
            TrajectoryParams {
                kind,
                omega_rad_s: 1.3,
                amplitude: 0.2,
                home: [0.0; MAX_AXES],
            },
            1,
        );
        let h = 1e-5;
        for i in 0..200 {
            let t = 0.037 * f64::from(i);
            let (_, v, a) = tr.scalar(t);
            let dp = (tr.scalar(t + h).0 - tr.scalar(t - h).0) / (2.0 * h);
            let dv = (tr.scalar(t + h).1 - tr.scalar(t - h).1) / (2.0 * h);
            assert!((dp - v).abs() < 1e-6, "{kind:?} t={t}: {dp} vs {v}");
            assert!((dv - a).abs() < 1e-5, "{kind:?} t={t}: {dv} vs {a}");
        }
    }

    #[test]
    fn derivatives_are_exact() {
        check_derivatives(TrajectoryKind::Sine);
        check_derivatives(TrajectoryKind::RampedSine);
    }

    #[test]
    fn ramped_sine_starts_at_rest() {
        let tr = Trajectory::new(
            TrajectoryParams {
                kind: TrajectoryKind::RampedSine,
                omega_rad_s: 1.0,
                amplitude: 1.0,
                home: [0.0; MAX_AXES],
            },
            1,
        );
        let (p, v, _) = tr.scalar(0.0);
        assert_eq!((p, v), (0.0, 0.0));
    }
}
