//! The control laws of the paper, pure: no clock, no I/O, no allocation, no logging.
//!
//! All share the time-delay estimate of eq. (8) and the injected error dynamics
//! of eq. (6). In the "simpler formulation" (22), per joint and with L the period,
//!
//! ```text
//!   τ(k) = τ(k−1) + λ̄·M̄·( v(k) − θ̈(k−1) ) [+ K_SA·sat(s(k), φ)   TDCSA, eq. 28-29]
//!   v(k) = θ̈d + K_D·ė + K_P·e                [+ ε̂(k)              TDCGE, eq. 17-18]
//!   ε̂(k) = K_GE·( ė + K_D·e + K_P·∫e dt )     (eq. 18)
//!   s(k) = ė + K_D·e + K_P·∫e dt              (sliding variable of the TDCSA)
//! ```
//!
//! where λ̄ = λL/(1+λL) when the first-order low-pass of eq. (23)-(24) is on and 1
//! otherwise.
//!
//! TDCGS, this project's fourth law, is TDCGE whose time-delay estimate takes
//! `mbar_stick` for M̄ while a stick detector says the joint is stuck: its last
//! `stick_window` positions all lie within a band ± `stick_band` (by default three
//! positions on one count, as the law was first written). There θ̈(k−1) = 0 holds no
//! quantization noise, so the larger M̄ ramps the command through the friction band
//! sooner without adding chattering (docs/reproduce.md). A band wider than the noise
//! also takes a slowly moving joint for a stuck one, which costs more than the ramp
//! gains; under encoder noise the default detector rarely fires and TDCGS falls back to
//! TDCGE, never behind it (tests/laws.rs).
//!
//! TDCNTSM, the literature baseline, is the time-delay estimate with a nonsingular
//! terminal sliding mode (Jin, Lee, Chang and Choi, IEEE Trans. Ind. Electron. 56(9),
//! 2009, on the manifold of Feng, Yu and Man, Automatica 38(12), 2002):
//!
//! ```text
//!   s = e + (1/β)·sig(ė)^γ,   1 < γ < 2,   sig(x)^a = |x|^a·sign(x)
//!   τ(k) = τ(k−1) + λ̄·M̄·( θ̈d + (β/γ)·sig(ė)^(2−γ) + K·sat(s/φ) − θ̈(k−1) )
//! ```
//!
//! which with an exact TDE gives ṡ = −(γ/β)·|ė|^(γ−1)·K·sat(s/φ).
//!
//! Velocity and the delayed acceleration come from numerical differentiation
//! of the measured (quantized) positions: θ̇(k) = (θ(k) − θ(k−1))/L and
//! θ̈(k−1) = (θ(k) − 2θ(k−1) + θ(k−2))/L², the central difference at k−1, which is the
//! newest acceleration a causal controller can know. τ(k−1) is the command actually
//! applied, after saturation, so that nothing winds up.

use config::{ControllerParams, JointGains, LawKind, MAX_STICK_WINDOW};
use hal::MAX_AXES;

/// Desired position, velocity and acceleration per joint, SI.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Reference {
    pub pos: [f64; MAX_AXES],
    pub vel: [f64; MAX_AXES],
    pub acc: [f64; MAX_AXES],
}

/// What a step computed, per joint: the command and the internals worth recording.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LawOutput {
    /// Saturated command, in the drive's unit.
    pub command: [f64; MAX_AXES],
    /// Tracking error e = θd − θ.
    pub error: [f64; MAX_AXES],
    /// Estimated velocity θ̇(k).
    pub velocity: [f64; MAX_AXES],
    /// Time-delay estimate of H, τ(k−1) − M̄·θ̈(k−1), eq. (8).
    pub tde: [f64; MAX_AXES],
    /// Gradient estimate ε̂ (TDCGE), eq. (18); zero otherwise.
    pub eps_hat: [f64; MAX_AXES],
    /// Sliding variable s: ė + K_D·e + K_P·∫e dt (TDCSA uses it), or TDCNTSM's
    /// e + (1/β)·sig(ė)^γ under that law.
    pub sliding: [f64; MAX_AXES],
    /// Bit i set if joint i was saturated.
    pub saturated: u32,
}

#[derive(Debug, Clone, Copy, Default)]
struct JointState {
    /// θ(k−1), θ(k−2).
    past: [f64; 2],
    /// τ(k−1), as applied.
    command: f64,
    /// ∫e dt.
    integral: f64,
    /// Last velocity estimate and last time-delay estimate of H, held across a gap.
    velocity: f64,
    tde: f64,
    /// The last positions, newest at `window_head` (TDCGS's stick detector), and how
    /// many of them are fresh (since a start or a gap).
    window: [f64; MAX_STICK_WINDOW],
    window_head: usize,
    window_len: usize,
}

impl JointState {
    /// Pushes θ(k) into the stick detector's window and says whether the last
    /// `stick_window` positions all lie within a band ± `stick_band` wide: the joint
    /// stuck, up to the encoder's noise. Bounded (at most [`MAX_STICK_WINDOW`]
    /// compares), allocation-free; a NaN position is never stuck.
    fn stuck(&mut self, theta: f64, g: &JointGains) -> bool {
        self.window_head = (self.window_head + 1) % MAX_STICK_WINDOW;
        self.window[self.window_head] = theta;
        self.window_len = (self.window_len + 1).min(MAX_STICK_WINDOW);
        let w = g.stick_window.clamp(2, MAX_STICK_WINDOW);
        if self.window_len < w {
            return false;
        }
        let (mut lo, mut hi) = (theta, theta);
        for j in 1..w {
            let x = self.window[(self.window_head + MAX_STICK_WINDOW - j) % MAX_STICK_WINDOW];
            lo = lo.min(x);
            hi = hi.max(x);
        }
        theta.is_finite() && hi - lo <= 2.0 * g.stick_band
    }
}

/// Any of [`LawKind::ALL`] for up to [`MAX_AXES`] joints with diagonal gains.
#[derive(Debug, Clone)]
pub struct TdcLaw {
    kind: LawKind,
    axes: usize,
    period_s: f64,
    lowpass: f64,
    gains: [JointGains; MAX_AXES],
    limit: [f64; MAX_AXES],
    state: [JointState; MAX_AXES],
    /// The next step starts from rest: θ(k−1) = θ(k−2) = θ(k) is then the truth.
    start_at_rest: bool,
    /// Fresh sample spacings since a gap (saturates at 2): velocity needs one, the
    /// delayed acceleration two; until then the last estimates are held. Negative right
    /// after a gap: see [`TdcLaw::resync`].
    fresh: i8,
}

impl TdcLaw {
    /// `limit` is the command magnitude the drive accepts, per joint.
    pub fn new(params: &ControllerParams, axes: usize, limit: [f64; MAX_AXES]) -> Self {
        let lowpass = match params.lowpass_cutoff_rad_s {
            Some(lambda) => {
                let l = lambda * params.period_s;
                l / (1.0 + l)
            }
            None => 1.0,
        };
        Self {
            kind: params.law,
            axes,
            period_s: params.period_s,
            lowpass,
            gains: params.joint,
            limit,
            state: [JointState::default(); MAX_AXES],
            start_at_rest: true,
            fresh: 2,
        }
    }

    pub fn kind(&self) -> LawKind {
        self.kind
    }

    /// New gains, law and low-pass from the next step on, the delay line, the integral
    /// and the last command kept: TDC's command is incremental (τ(k) = τ(k−1) + M̄·(v −
    /// θ̈(k−1)) through the low-pass), so new gains change the next command by no more
    /// than the error terms they scale. Allocation-free.
    pub fn retune(&mut self, params: &ControllerParams) {
        let fresh = Self::new(params, self.axes, self.limit);
        if fresh.kind != self.kind {
            // The integral enters TDCSA's and TDCGE's sliding variable, not TDC's: a law
            // switched to starts it afresh rather than with what TDC let accumulate.
            for s in &mut self.state {
                s.integral = 0.0;
            }
        }
        self.kind = fresh.kind;
        self.lowpass = fresh.lowpass;
        self.gains = fresh.gains;
    }

    /// Starts the delay line from rest at the first measured position and with the
    /// given previous command (zero unless the drive was already holding a load).
    pub fn reset(&mut self, command: &[f64; MAX_AXES]) {
        for (s, c) in self.state.iter_mut().zip(command) {
            *s = JointState {
                command: *c,
                ..JointState::default()
            };
        }
        self.start_at_rest = true;
        self.fresh = 2;
    }

    /// Restarts numerical differentiation after a gap in the sampling (skipped periods),
    /// keeping the last applied command and the integral: differences across the gap
    /// would read as a huge velocity and acceleration. The joint is moving, so unlike a
    /// start from rest nothing is assumed of it: the last velocity estimate is held for
    /// one step and the last time-delay estimate of H for two, until fresh samples give
    /// new ones.
    ///
    /// The first step after the gap still sees the sample taken before it (the drive
    /// answered the last command before the overrun), so the gap in the samples lies
    /// between that step and the next: differences resume only from the second step on.
    pub fn resync(&mut self) {
        for s in &mut self.state {
            s.window_len = 0;
        }
        self.start_at_rest = false;
        self.fresh = -1;
    }

    /// One control step from the reference at time k and the measured positions θ(k).
    pub fn step(&mut self, reference: &Reference, position: &[f64; MAX_AXES]) -> LawOutput {
        let l = self.period_s;
        let mut out = LawOutput::default();
        for i in 0..self.axes {
            let g = &self.gains[i];
            let st = &mut self.state[i];
            let theta = position[i];
            if self.start_at_rest {
                st.past = [theta, theta];
                st.window = [theta; MAX_STICK_WINDOW];
                st.window_len = MAX_STICK_WINDOW;
            }
            let velocity = if self.fresh >= 1 {
                (theta - st.past[0]) / l
            } else {
                st.velocity
            };
            let accel_prev = (theta - 2.0 * st.past[0] + st.past[1]) / (l * l);
            let have_accel = self.fresh >= 2;
            let e = reference.pos[i] - theta;
            let e_dot = reference.vel[i] - velocity;
            st.integral += e * l;
            // The window moves under every law, so that one switched to TDCGS online
            // finds it current.
            let still = st.stuck(theta, g);
            let stuck = self.kind == LawKind::Tdcgs && still;
            let mut sliding = e_dot + g.k_d * e + g.k_p * st.integral;
            let mut eps_hat = 0.0;
            let v = if self.kind == LawKind::Tdcntsm {
                // The NTSM's injected dynamics, eq. (7)-(9) of Jin et al.: with an exact
                // TDE, ṡ = −(γ/β)·|ė|^(γ−1)·K·sat(s/φ).
                let n = &g.ntsm;
                sliding = e + sig(e_dot, n.gamma) / n.beta;
                reference.acc[i]
                    + n.beta / n.gamma * sig(e_dot, 2.0 - n.gamma)
                    + n.k * sat(sliding, n.phi)
            } else {
                let mut v = reference.acc[i] + g.k_d * e_dot + g.k_p * e;
                if self.kind.has_gradient_estimator() {
                    eps_hat = g.k_ge * sliding;
                    v += eps_hat;
                }
                v
            };
            // TDCGS: while the stick detector says the joint is stuck, the estimate may
            // take the larger M̄: the ramp through the friction band is faster there.
            let mbar = if stuck { g.mbar_stick } else { g.mbar };
            let (tde, mut tau) = if have_accel {
                let tde = st.command - mbar * accel_prev;
                (tde, st.command + self.lowpass * mbar * (v - accel_prev))
            } else {
                // τ = Ĥ + M̄·v with the held Ĥ, through the same low-pass.
                (
                    st.tde,
                    st.command + self.lowpass * (st.tde + g.mbar * v - st.command),
                )
            };
            if self.kind == LawKind::Tdcsa {
                tau += g.k_sa * sat(sliding, g.phi);
            }
            let lim = self.limit[i];
            let applied = tau.clamp(-lim, lim);
            if applied != tau {
                out.saturated |= 1 << i;
            }
            st.command = applied;
            st.past = [theta, st.past[0]];
            st.velocity = velocity;
            st.tde = tde;
            out.command[i] = applied;
            out.error[i] = e;
            out.velocity[i] = velocity;
            out.tde[i] = tde;
            out.eps_hat[i] = eps_hat;
            out.sliding[i] = sliding;
        }
        self.start_at_rest = false;
        self.fresh = self.fresh.saturating_add(1).min(2);
        out
    }
}

/// sig(x)^a = |x|^a·sign(x), with sig(0)^a = 0 (and NaN for a NaN).
pub fn sig(x: f64, a: f64) -> f64 {
    if x == 0.0 {
        0.0
    } else {
        x.abs().powf(a).copysign(x)
    }
}

/// The saturation function of eq. (29).
pub fn sat(s: f64, phi: f64) -> f64 {
    if s.abs() < phi { s / phi } else { s.signum() }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(kind: LawKind, k_ge: f64) -> ControllerParams {
        let g = JointGains {
            mbar: 1.0,
            k_d: 20.0,
            k_p: 100.0,
            k_ge,
            k_sa: 0.0,
            phi: 0.0,
            mbar_stick: 2.0,
            stick_band: 0.0,
            stick_window: 3,
            ntsm: config::NtsmGains {
                beta: 10.0,
                gamma: 1.5,
                k: 5.0,
                phi: 0.01,
            },
        };
        ControllerParams {
            period_s: 1e-3,
            duration_s: 1.0,
            evaluate_from_s: 0.0,
            law: kind,
            lowpass_cutoff_rad_s: None,
            joint: [g; MAX_AXES],
            envelope: [config::AxisEnvelope::OPEN; MAX_AXES],
            goal_time_s: 1.0,
            setpoint_timeout_s: 0.02,
            tde_watch: config::TdeWatch {
                window: 200,
                fraction: 0.5,
            },
        }
    }

    /// An ideal unit inertia with a chosen H(k) acting on it, stepped exactly once per
    /// period (piecewise-constant input): θ̈ over period k is (τ(k) − H(k))/M.
    struct Ideal {
        x: f64,
        v: f64,
    }

    impl Ideal {
        fn step(&mut self, tau: f64, h: f64, l: f64) -> f64 {
            let a = tau - h;
            self.x += self.v * l + 0.5 * a * l * l;
            self.v += a * l;
            a
        }
    }

    #[test]
    fn tdcgs_takes_mbar_stick_only_while_the_encoder_shows_the_joint_stuck() {
        let r = Reference {
            acc: [0.4; MAX_AXES],
            ..Reference::default()
        };
        let run = |kind: LawKind, positions: &[f64]| {
            let mut law = TdcLaw::new(&params(kind, 50.0), 1, [1e9; MAX_AXES]);
            let mut out = Vec::new();
            for p in positions {
                let mut pos = [0.0; MAX_AXES];
                pos[0] = *p;
                out.push(law.step(&r, &pos).command[0]);
            }
            out
        };
        // Stuck: the same count three times running. The increment of TDC's command is
        // M̄·(v − θ̈(k−1)) with θ̈ = 0: twice as large with mbar_stick = 2·mbar.
        let stuck = [0.0; 4];
        let (ge, gs) = (run(LawKind::Tdcge, &stuck), run(LawKind::Tdcgs, &stuck));
        for k in 1..4 {
            let (a, b) = (ge[k] - ge[k - 1], gs[k] - gs[k - 1]);
            assert!(
                a > 0.0 && (b / a - 2.0).abs() < 1e-9,
                "step {k}: {b} against {a}"
            );
        }
        // Moving: every position a new count, the two laws make the same increments
        // (the first step, from rest, is a stuck one).
        let moving: Vec<f64> = (0..6).map(|k| 1e-4 * (k * k) as f64).collect();
        let (ge, gs) = (run(LawKind::Tdcge, &moving), run(LawKind::Tdcgs, &moving));
        for k in 2..6 {
            let (a, b) = (ge[k] - ge[k - 1], gs[k] - gs[k - 1]);
            assert!((a - b).abs() < 1e-9 * a.abs(), "step {k}: {b} against {a}");
        }
    }

    /// TDCNTSM on an exact-TDE plant (a unit double integrator under a constant load, M̄
    /// = M): from an error outside the boundary layer, s falls as
    /// ṡ = −(γ/β)·|ė|^(γ−1)·K·sat(s/φ) predicts, step by step, into the layer, and e
    /// and ė follow it to rest.
    #[test]
    fn tdcntsm_s_decays_as_its_reaching_law_predicts_on_an_exact_tde_plant() {
        // A fine period, so that the discrete loop (the velocity a backward difference,
        // the TDE a period late) is close to the continuous analysis.
        let l = 1e-4;
        let mut p = params(LawKind::Tdcntsm, 0.0);
        p.period_s = l;
        let n = p.joint[0].ntsm;
        let mut law = TdcLaw::new(&p, 1, [f64::INFINITY; MAX_AXES]);
        let mut plant = Ideal { x: -0.02, v: 0.0 };
        let r = Reference::default();
        let mut history = Vec::new();
        for _ in 0..30_000 {
            let out = law.step(&r, &[plant.x, 0.0, 0.0, 0.0, 0.0, 0.0]);
            plant.step(out.command[0], 0.3, l);
            history.push((out.sliding[0], reference_minus(out.velocity[0])));
        }
        let predicted = |(s, e_dot): (f64, f64)| {
            -(n.gamma / n.beta) * e_dot.abs().powf(n.gamma - 1.0) * n.k * sat(s, n.phi)
        };
        let (mut compared, mut worst) = (0, 0.0f64);
        let mut entered = None;
        for k in 20..history.len() - 1 {
            let (a, b) = (history[k], history[k + 1]);
            let measured = (b.0 - a.0) / l;
            let model = 0.5 * (predicted(a) + predicted(b));
            // Where the prediction is well above the rounding of a difference of s.
            if model.abs() > 1e-3 {
                compared += 1;
                worst = worst.max((measured / model - 1.0).abs());
            }
            if entered.is_none() && a.0.abs() < n.phi {
                entered = Some(k);
            }
        }
        assert!(compared > 200, "only {compared} steps compared");
        assert!(
            worst < 0.03,
            "ṡ off its reaching law by {:.1} %",
            100.0 * worst
        );
        let entered = entered.expect("s reaches the boundary layer");
        // Before it, s only falls (sat = 1); after it, it stays inside.
        assert!(history[20..entered].windows(2).all(|w| w[1].0 <= w[0].0));
        assert!(history[entered..].iter().all(|h| h.0.abs() < n.phi));
        assert!(
            plant.x.abs() < 1e-4 && plant.v.abs() < 1e-3,
            "{} {}",
            plant.x,
            plant.v
        );
    }

    /// ė = θ̇d − θ̂̇ with θ̇d = 0.
    fn reference_minus(velocity: f64) -> f64 {
        -velocity
    }

    #[test]
    fn sig_keeps_the_sign_and_raises_the_magnitude() {
        assert_eq!(sig(-4.0, 0.5), -2.0);
        assert_eq!(sig(9.0, 1.5), 27.0);
        assert_eq!(sig(0.0, 0.5), 0.0);
        assert!(sig(f64::NAN, 1.5).is_nan());
    }

    #[test]
    fn no_law_panics_or_hides_a_non_finite_input() {
        for kind in LawKind::ALL {
            let mut p = params(kind, 50.0);
            p.joint[0].k_sa = 1.0;
            p.joint[0].phi = 0.1;
            let mut law = TdcLaw::new(&p, 1, [10.0; MAX_AXES]);
            let r = Reference::default();
            law.step(&r, &[0.0; MAX_AXES]);
            let out = law.step(&r, &[f64::NAN; MAX_AXES]);
            assert!(
                !out.command[0].is_finite() || out.command[0].abs() <= 10.0,
                "{kind}"
            );
            let mut bad = Reference::default();
            bad.vel[0] = f64::INFINITY;
            let _ = law.step(&bad, &[0.0; MAX_AXES]);
        }
    }

    #[test]
    fn tdcgs_s_stick_detector_holds_through_noise_within_its_band_and_not_past_it() {
        // A still joint read with ±1 count of noise (band ±1.5 counts over 8 periods)
        // is stuck: TDCGS's increment is mbar_stick·(v − θ̈(k−1)); a joint that moves
        // 4 counts a period is not, and TDCGS makes TDCGE's increments.
        let (l, res) = (1e-3, 1e-5);
        let mut p = params(LawKind::Tdcgs, 50.0);
        p.joint[0].stick_band = 1.5 * res;
        p.joint[0].stick_window = 8;
        let r = Reference {
            acc: [0.4; MAX_AXES],
            ..Reference::default()
        };
        let noise = [
            0.0, 1.0, -1.0, 0.0, 1.0, 1.0, -1.0, 0.0, -1.0, 1.0, 0.0, -1.0,
        ];
        let run = |p: &ControllerParams, positions: &[f64]| {
            let mut law = TdcLaw::new(p, 1, [1e9; MAX_AXES]);
            positions
                .iter()
                .map(|x| {
                    let mut pos = [0.0; MAX_AXES];
                    pos[0] = *x;
                    law.step(&r, &pos)
                })
                .collect::<Vec<_>>()
        };
        let x: Vec<f64> = noise.iter().map(|n| n * res).collect();
        let gs = run(&p, &x);
        let g = &p.joint[0];
        for k in 2..x.len() {
            let v = 0.4 + g.k_d * (-gs[k].velocity[0]) + g.k_p * (-x[k]) + gs[k].eps_hat[0];
            let accel = (x[k] - 2.0 * x[k - 1] + x[k - 2]) / (l * l);
            let expected = g.mbar_stick * (v - accel);
            let increment = gs[k].command[0] - gs[k - 1].command[0];
            assert!(
                (increment - expected).abs() < 1e-9 * expected.abs().max(1.0),
                "step {k}: {increment} against {expected}"
            );
        }
        let moving: Vec<f64> = (0..12).map(|k| 4.0 * res * f64::from(k)).collect();
        let mut ge = p;
        ge.law = LawKind::Tdcge;
        let (a, b) = (run(&p, &moving), run(&ge, &moving));
        // (The first step, from rest, is a stuck one.)
        for k in 2..moving.len() {
            let (da, db) = (
                a[k].command[0] - a[k - 1].command[0],
                b[k].command[0] - b[k - 1].command[0],
            );
            assert!(
                (da - db).abs() < 1e-9 * da.abs(),
                "step {k}: {da} against {db}"
            );
        }
    }

    #[test]
    fn sat_is_linear_inside_the_boundary_layer_and_a_sign_outside() {
        assert_eq!(sat(0.5, 2.0), 0.25);
        assert_eq!(sat(-3.0, 2.0), -1.0);
        assert_eq!(sat(2.0, 2.0), 1.0);
    }

    #[test]
    fn saturated_command_is_what_is_fed_back() {
        let mut law = TdcLaw::new(&params(LawKind::Tdc, 0.0), 1, [1.0; MAX_AXES]);
        let mut r = Reference::default();
        r.pos[0] = 1.0; // a huge step: u = K_P·1 = 100 ≫ limit
        let first = law.step(&r, &[0.0; MAX_AXES]);
        assert_eq!(first.command[0], 1.0);
        assert_eq!(first.saturated, 1);
        // Next step, no motion: τ = τ(k−1) + M̄(v − 0) would be 1 + ~100 if the unsaturated
        // value had been kept; it must stay clamped and the TDE must read 1.0.
        let second = law.step(&r, &[0.0; MAX_AXES]);
        assert_eq!(second.tde[0], 1.0);
        assert_eq!(second.command[0], 1.0);
    }

    /// With K_GE = 0 the estimator does nothing; with K_GE > 0 the closed loop turns
    /// a TDE error ε into ε̃ = ε̂ − ε, and eq. (20) says |ε̃/ε| = (ω/K)/√(1+(ω/K)²).
    fn estimator_gain(k_ge: f64, omega: f64) -> f64 {
        let l = 1e-3;
        let kind = if k_ge > 0.0 {
            LawKind::Tdcge
        } else {
            LawKind::Tdc
        };
        let mut law = TdcLaw::new(&params(kind, k_ge), 1, [f64::INFINITY; MAX_AXES]);
        let mut plant = Ideal { x: 0.0, v: 0.0 };
        // H(k) − H(k−1) = M̄·ε(k): with the TDE one period late, ε is exactly the TDE
        // error of eq. (11). Choose ε(k) = sin(ω t).
        let mut h = 0.0;
        let r = Reference::default();
        // Settle for 20 s, then fit over whole periods covering at least 5 s.
        let period_steps = core::f64::consts::TAU / omega / l;
        let window = ((5.0 / l / period_steps).ceil() * period_steps) as usize;
        let n = 20_000 + window;
        let (mut se, mut ce, mut st, mut ct) = (0.0, 0.0, 0.0, 0.0);
        let mut count = 0usize;
        let mut edot_prev = 0.0;
        for k in 0..n {
            let t = k as f64 * l;
            let out = law.step(&r, &[plant.x, 0.0, 0.0, 0.0, 0.0, 0.0]);
            let eps = (omega * t).sin();
            h += eps;
            plant.step(out.command[0], h, l);
            // ε̃ = −(ë + K_D ė + K_P e) (eq. 14), from the true state.
            let e = -plant.x;
            let e_dot = -plant.v;
            let e_ddot = (e_dot - edot_prev) / l;
            let eps_tilde = -(e_ddot + 20.0 * e_dot + 100.0 * e);
            edot_prev = e_dot;
            if k >= n - window {
                let (s, c) = (omega * t).sin_cos();
                se += eps * s;
                ce += eps * c;
                st += eps_tilde * s;
                ct += eps_tilde * c;
                count += 1;
            }
        }
        assert!(count > 1000);
        (st * st + ct * ct).sqrt() / (se * se + ce * ce).sqrt()
    }

    #[test]
    fn gradient_estimator_is_the_high_pass_filter_of_eq_20() {
        // Frequencies well below the sampling rate (ωL ≤ 0.1), where the discrete loop
        // is close to the continuous analysis of section 3.2.
        let k = 50.0;
        for omega in [2.0, 10.0, 25.0, 50.0, 100.0] {
            let measured = estimator_gain(k, omega);
            let r = omega / k;
            let formula = r / (1.0 + r * r).sqrt();
            assert!(
                (measured - formula).abs() < 0.05 * formula + 0.01,
                "ω = {omega}: measured {measured:.4}, eq. (20) gives {formula:.4}"
            );
        }
    }

    #[test]
    fn without_the_estimator_the_tde_error_passes_unfiltered() {
        // The same measurement on plain TDC: ε̃ = −ε at every frequency, gain 1.
        for omega in [5.0, 50.0] {
            let g = estimator_gain(0.0, omega);
            assert!((g - 1.0).abs() < 0.05, "ω = {omega}: {g}");
        }
    }

    #[test]
    fn the_lowpass_of_eq_24_scales_the_increment_by_lambda_l_over_one_plus_lambda_l() {
        let mut r = Reference::default();
        r.pos[0] = 0.01;
        let plain = TdcLaw::new(&params(LawKind::Tdc, 0.0), 1, [f64::INFINITY; MAX_AXES])
            .step(&r, &[0.0; MAX_AXES])
            .command[0];
        let mut p = params(LawKind::Tdc, 0.0);
        p.lowpass_cutoff_rad_s = Some(100.0); // λL = 0.1
        let filtered = TdcLaw::new(&p, 1, [f64::INFINITY; MAX_AXES])
            .step(&r, &[0.0; MAX_AXES])
            .command[0];
        assert!(
            (filtered - plain * 0.1 / 1.1).abs() < 1e-12,
            "{filtered} vs {plain}"
        );
    }

    #[test]
    fn tdcsa_adds_the_saturated_switching_term_and_tdcge_the_estimate() {
        let mut r = Reference::default();
        r.pos[0] = 0.001;
        let tdc = TdcLaw::new(&params(LawKind::Tdc, 0.0), 1, [f64::INFINITY; MAX_AXES])
            .step(&r, &[0.0; MAX_AXES]);
        let mut p = params(LawKind::Tdcsa, 0.0);
        p.joint[0].k_sa = 2.0;
        p.joint[0].phi = 1.0;
        let sa = TdcLaw::new(&p, 1, [f64::INFINITY; MAX_AXES]).step(&r, &[0.0; MAX_AXES]);
        // s = ė + K_D e + K_P ∫e = 0 + 20·0.001 + 100·0.001·0.001 = 0.0201, inside φ = 1.
        let s = 20.0 * 0.001 + 100.0 * 0.001 * 0.001;
        assert!((sa.sliding[0] - s).abs() < 1e-15);
        assert!((sa.command[0] - tdc.command[0] - 2.0 * s).abs() < 1e-12);
        let ge = TdcLaw::new(&params(LawKind::Tdcge, 50.0), 1, [f64::INFINITY; MAX_AXES])
            .step(&r, &[0.0; MAX_AXES]);
        assert!((ge.eps_hat[0] - 50.0 * s).abs() < 1e-12);
        // M̄ = 1: the command rises by M̄·ε̂.
        assert!((ge.command[0] - tdc.command[0] - 50.0 * s).abs() < 1e-12);
    }

    #[test]
    fn after_a_gap_the_law_holds_its_estimates_instead_of_differencing_across_it() {
        // A unit inertia tracking a sine under a constant load; then 20 periods pass
        // unsampled (an overrun skipped), the load still acting on the held command.
        let run = |resync: bool| {
            let l = 1e-3;
            let mut law = TdcLaw::new(&params(LawKind::Tdc, 0.0), 1, [f64::INFINITY; MAX_AXES]);
            let mut plant = Ideal { x: 0.0, v: 0.0 };
            let load = 3.0;
            let mut k = 0u64;
            let mut peak_after = 0.0f64;
            let mut tau = 0.0;
            let reference = |k: u64| {
                let t = k as f64 * l;
                let mut r = Reference::default();
                r.pos[0] = 0.1 * (2.0 * t).sin();
                r.vel[0] = 0.2 * (2.0 * t).cos();
                r.acc[0] = -0.4 * (2.0 * t).sin();
                r
            };
            for step in 0..1500 {
                if step == 1000 {
                    for _ in 0..20 {
                        plant.step(tau, load, l);
                    }
                    k += 20;
                    if resync {
                        law.resync();
                    }
                }
                tau = law
                    .step(&reference(k), &[plant.x, 0.0, 0.0, 0.0, 0.0, 0.0])
                    .command[0];
                if step >= 1000 {
                    peak_after = peak_after.max(tau.abs());
                }
                plant.step(tau, load, l);
                k += 1;
            }
            peak_after
        };
        // Holding a load of 3 needs about 3; a sine of 0.1 rad at 2 rad/s adds 0.4.
        let with = run(true);
        let without = run(false);
        assert!(with < 10.0, "with resync the command peaks at {with}");
        assert!(
            without > 10.0 * with,
            "differencing across the gap should kick: {without}"
        );
    }

    #[test]
    fn a_retune_keeps_the_state_and_its_gains_act_from_the_next_step() {
        let p = params(LawKind::Tdc, 0.0);
        let (mut a, mut b) = (
            TdcLaw::new(&p, 1, [100.0; MAX_AXES]),
            TdcLaw::new(&p, 1, [100.0; MAX_AXES]),
        );
        let mut r = Reference::default();
        let mut x = [0.0; MAX_AXES];
        for k in 0..50 {
            r.pos[0] = 0.01 * (k as f64 * 0.01).sin();
            x[0] = 0.9 * r.pos[0];
            assert_eq!(a.step(&r, &x), b.step(&r, &x));
        }
        let mut stiffer = p;
        stiffer.joint[0].k_p *= 4.0;
        b.retune(&stiffer);
        r.pos[0] += 1e-4;
        let (ua, ub) = (a.step(&r, &x), b.step(&r, &x));
        // The same delay line and last command (the estimate of H is equal) ...
        assert_eq!(ua.tde[0], ub.tde[0]);
        // ... and the new gain's term, M̄·ΔK_P·e, is all that differs.
        let expected = p.joint[0].mbar * 3.0 * p.joint[0].k_p * ua.error[0];
        assert!(
            ((ub.command[0] - ua.command[0]) - expected).abs() < 1e-12,
            "{} vs {} (expected a difference of {expected})",
            ub.command[0],
            ua.command[0]
        );
        assert!(expected.abs() > 1e-9, "the test's error is not zero");
    }
}
