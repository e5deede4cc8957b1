//! The spatial RRR arm standing in for the Faraman-AT2 of section 4.2.
//!
//! Three revolute joints (waist, shoulder, elbow) of a PUMA-like arm, each driven by a
//! motor through a gear of ratio `g`. Link geometry follows the standard
//! Denavit-Hartenberg convention: frame i is fixed to link i, which joint i turns about
//! z_(i−1), and `A_i = Rot_z(θ_i) · Trans_z(d_i) · Trans_x(a_i) · Rot_x(α_i)`. Each link
//! carries a mass, a centre of mass and an inertia tensor about it, in frame i. Gravity
//! acts along −z of the base frame.
//!
//! The equation of motion, at the joints, is
//!
//! ```text
//!   (M(θ) + G_r) θ̈ + C(θ, θ̇) θ̇ + G(θ) = g ⊙ τ_m − F(θ̇),   G_r = diag(g_i² · J_m,i)
//! ```
//!
//! with τ_m the motor torques (the drive's command, N·m), `G_r` the rotor inertias
//! reflected through the gears (their gyroscopic coupling with the moving links is
//! neglected, as in the usual geared-arm model) and F the joint-side friction. Everything
//! is exact rigid-body mechanics, evaluated in the base frame on fixed-size `nalgebra`
//! types, without heap allocation:
//! - [`ArmModel::inverse_dynamics`]: recursive Newton-Euler (RNEA);
//! - [`ArmModel::mass_matrix`]: `M = Σ_k m_k J_v,kᵀ J_v,k + J_ω,kᵀ I_k J_ω,k` from the
//!   link Jacobians (the kinetic energy's definition; the tests check it against RNEA
//!   with unit accelerations);
//! - [`ArmModel::bias`]: `C θ̇ + G` by one RNEA pass with θ̈ = 0;
//! - [`ArmModel::coriolis_matrix`]: the factorization of C for which Ṁ − 2C is skew;
//! - [`ArmModel::forward_dynamics`]: `θ̈` from the 3×3 system by its Cholesky factor
//!   ([`spd_inverse`]).
//!
//! [`Arm::step`] integrates by semi-implicit Euler with the friction implicit and
//! set-valued: viscous friction enters the 3×3 system matrix, and Coulomb friction and
//! stiction are solved as a box-constrained problem on the Delassus matrix
//! `W = (M + G_r + h·B)⁻¹` by projected Gauss-Seidel, each joint's projection being
//! [`friction::project`], so that a joint whose friction can hold it stays exactly
//! still (at the breakaway level while stuck, see [`friction::level`]) while the others
//! move.

use config::{ARM_JOINTS, FrictionParams, PlantModel};
use nalgebra::{Matrix3, Vector3};

use crate::friction;

type V3 = Vector3<f64>;
type M3 = Matrix3<f64>;

/// Most sweeps of projected Gauss-Seidel per step. The Delassus matrix of a geared arm
/// is strongly diagonally dominant (the reflected rotor inertia sits on the diagonal),
/// so a few sweeps converge to rounding; the loop stops as soon as they have.
const MAX_SWEEPS: usize = 12;

/// Projected Gauss-Seidel stops when no impulse changed by more than this fraction of
/// the largest friction impulse the step allows: the velocity error left is then below
/// 1e-10 of what friction can change in one step, far below anything the encoders see.
const SWEEP_TOLERANCE: f64 = 1e-10;

pub use config::arm::{ArmModel, Kinematics, spd_inverse};

/// A compliant gear per joint (a two-mass joint): the rotor, reflected to the joint as
/// g²·J_m, is coupled to the link through a spring of `stiffness`, a damper of
/// `damping` and a dead band of `2·half_backlash`, all at the joint side. A joint with
/// zero stiffness is rigid (its rotor stays in the link's mass matrix).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transmission {
    pub stiffness: [f64; ARM_JOINTS],
    pub damping: [f64; ARM_JOINTS],
    pub half_backlash: [f64; ARM_JOINTS],
    /// The friction acting on the rotor, at the joint side (the rest acts on the link).
    pub motor_friction: [FrictionParams; ARM_JOINTS],
}

impl Transmission {
    /// The torque the gear passes from motor to link, at the joint side, for the
    /// deflection `delta = θ_m − θ` and its rate: zero inside the backlash band, else
    /// spring and damper on the deflection beyond it.
    pub fn torque(&self, i: usize, delta: f64, rate: f64) -> f64 {
        let hb = self.half_backlash[i];
        let beyond = if delta > hb {
            delta - hb
        } else if delta < -hb {
            delta + hb
        } else {
            return 0.0;
        };
        self.stiffness[i] * beyond + self.damping[i] * rate
    }
}

/// The arm in motion: model, friction and state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arm {
    model: ArmModel,
    friction: [FrictionParams; ARM_JOINTS],
    /// Joint angles, rad.
    pub position: V3,
    /// Joint velocities, rad/s.
    pub velocity: V3,
    /// Friction impulses of the last step (warm start of the solver), N·m·s.
    impulse: V3,
    /// The compliant gears, if any.
    transmission: Option<Transmission>,
    /// The rotors' angles and velocities in joint units (motor angle / gear), where a
    /// joint is compliant; equal to the link's where it is rigid.
    pub motor_position: V3,
    pub motor_velocity: V3,
}

impl Arm {
    /// The arm of a validated `PlantModel::RrrArm`, at rest at `position`.
    pub fn new(
        model: &PlantModel,
        friction: [FrictionParams; ARM_JOINTS],
        position: [f64; ARM_JOINTS],
    ) -> Option<Self> {
        Some(Self {
            model: ArmModel::new(model)?,
            friction,
            position: V3::from(position),
            velocity: V3::zeros(),
            impulse: V3::zeros(),
            transmission: None,
            motor_position: V3::from(position),
            motor_velocity: V3::zeros(),
        })
    }

    /// Makes the joints with a stiffness compliant (two-mass), each rotor placed where
    /// its gear holds the link's gravity at rest; `friction` of the link is kept and
    /// the transmission's `motor_friction` acts on the rotors.
    pub fn with_transmission(mut self, t: Transmission) -> Self {
        let g = self
            .model
            .gravity_torque(&self.model.kinematics(&self.position));
        for i in 0..ARM_JOINTS {
            let k = t.stiffness[i];
            if k > 0.0 {
                let hb = t.half_backlash[i].copysign(g[i]);
                self.motor_position[i] = self.position[i] + g[i] / k + hb;
            }
        }
        self.transmission = Some(t);
        self
    }

    /// The angles the motor encoders see, in joint units (rad at the joint).
    pub fn encoder_position(&self) -> V3 {
        if self.transmission.is_some() {
            self.motor_position
        } else {
            self.position
        }
    }

    pub fn model(&self) -> &ArmModel {
        &self.model
    }

    pub fn friction(&self, joint: usize) -> Option<FrictionParams> {
        self.friction.get(joint).copied()
    }

    pub fn friction_mut(&mut self, joint: usize) -> Option<&mut FrictionParams> {
        self.friction.get_mut(joint)
    }

    /// Kinetic plus potential energy, J.
    pub fn energy(&self) -> f64 {
        let kin = self.model.kinematics(&self.position);
        self.model.kinetic_energy(&kin, &self.velocity) + self.model.potential_energy(&kin)
    }

    /// One semi-implicit Euler step of length `h` under motor torques `motor_torque`
    /// (N·m at the motors, already limited by the drive).
    ///
    /// With A = M + G_r + h·B (B the viscous coefficients) the step is
    /// `A·θ̇⁺ = (M + G_r)·θ̇ + h·(g ⊙ τ_m − Cθ̇ − G) − λ`, `θ⁺ = θ + h·θ̇⁺`, where the
    /// dry-friction impulse λ satisfies, per joint, |λ_i| ≤ h·F_i (F_i the stiction level
    /// if the joint was still, else the Coulomb/Stribeck level) with λ_i opposing θ̇⁺_i,
    /// and θ̇⁺_i = 0 whenever |λ_i| < h·F_i.
    pub fn step(&mut self, motor_torque: &[f64; ARM_JOINTS], h: f64) {
        let m = &self.model;
        let kin = m.kinematics(&self.position);
        let mut mass = m.mass_matrix(&kin);
        let mut tau = m.gear().component_mul(&V3::from(*motor_torque));
        if let Some(t) = &self.transmission {
            // Two-mass joints: the rotor moves on its own (friction implicit, the gear's
            // torque explicit), and the link feels only the gear's torque.
            for i in 0..ARM_JOINTS {
                if t.stiffness[i] == 0.0 {
                    self.motor_position[i] = self.position[i];
                    self.motor_velocity[i] = self.velocity[i];
                    continue;
                }
                let delta = self.motor_position[i] - self.position[i];
                let rate = self.motor_velocity[i] - self.velocity[i];
                let gear = t.torque(i, delta, rate);
                let rotor = m.rotor_inertia()[i];
                self.motor_velocity[i] = friction::step_velocity(
                    &t.motor_friction[i],
                    rotor,
                    self.motor_velocity[i],
                    tau[i] - gear,
                    h,
                );
                self.motor_position[i] += h * self.motor_velocity[i];
                mass[(i, i)] -= rotor;
                tau[i] = gear;
            }
        }
        let rhs = mass * self.velocity + h * (tau - m.bias(&kin, &self.velocity));
        let mut a = mass;
        let mut cap = V3::zeros();
        for i in 0..ARM_JOINTS {
            a[(i, i)] += h * self.friction[i].viscous;
            cap[i] = h * friction::level(&self.friction[i], self.velocity[i]);
        }
        let Some(w) = spd_inverse(&a) else {
            // Unreachable for a validated model (rotor inertias are positive).
            return;
        };
        let v_free = w * rhs;
        let v = if cap == V3::zeros() {
            self.impulse = V3::zeros();
            v_free
        } else {
            self.solve_dry_friction(&w, &v_free, &cap)
        };
        self.velocity = v;
        self.position += h * v;
    }

    /// Projected Gauss-Seidel on `θ̇⁺ = v_free − W·λ`, |λ_i| ≤ cap_i, warm-started from
    /// the previous step's impulses. Returns θ̇⁺ with stuck joints exactly at zero.
    fn solve_dry_friction(&mut self, w: &M3, v_free: &V3, cap: &V3) -> V3 {
        let mut lambda = self.impulse;
        for i in 0..ARM_JOINTS {
            lambda[i] = lambda[i].clamp(-cap[i], cap[i]);
        }
        let mut stuck = [false; ARM_JOINTS];
        let inv_diag = V3::new(1.0 / w[(0, 0)], 1.0 / w[(1, 1)], 1.0 / w[(2, 2)]);
        let tol = SWEEP_TOLERANCE * cap.amax();
        for _ in 0..MAX_SWEEPS {
            let mut change: f64 = 0.0;
            for i in 0..ARM_JOINTS {
                let wii = w[(i, i)];
                // Velocity of joint i if its own impulse were zero.
                let r = v_free[i] - w.row(i).transpose().dot(&lambda) + wii * lambda[i];
                let vi = friction::project(r, wii * cap[i]);
                let new = (r - vi) * inv_diag[i];
                change = change.max((new - lambda[i]).abs());
                lambda[i] = new;
                stuck[i] = vi == 0.0;
            }
            if change <= tol {
                break;
            }
        }
        self.impulse = lambda;
        let mut v = v_free - w * lambda;
        for i in 0..ARM_JOINTS {
            if stuck[i] {
                v[i] = 0.0;
            }
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use config::{Preset, Source};
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    fn preset() -> Preset {
        let source = Source::embedded("faraman-at2").expect("embedded preset");
        config::load(&source, &[]).unwrap_or_else(|e| panic!("{e}"))
    }

    fn model() -> ArmModel {
        ArmModel::new(&preset().plant.model).expect("rrr-arm")
    }

    fn random_v3(rng: &mut Pcg64Mcg, scale: f64) -> V3 {
        V3::from_fn(|_, _| scale * rng.random_range(-1.0..1.0))
    }

    fn unit(j: usize) -> V3 {
        V3::from_fn(|i, _| if i == j { 1.0 } else { 0.0 })
    }

    #[test]
    fn mass_matrix_is_symmetric_positive_definite_and_equals_rnea_with_unit_accelerations() {
        let m = model();
        let mut rng = Pcg64Mcg::seed_from_u64(7);
        for _ in 0..500 {
            let q = random_v3(&mut rng, std::f64::consts::PI);
            let kin = m.kinematics(&q);
            let mass = m.mass_matrix(&kin);
            let scale = mass.amax();
            assert!((mass - mass.transpose()).amax() <= 1e-14 * scale, "{mass}");
            let eig = mass.symmetric_eigenvalues();
            assert!(eig.min() > 0.0, "q = {q}: eigenvalues {eig}");
            assert!(mass.cholesky().is_some());
            // Independent of the Jacobian form: column j is the torque RNEA needs for
            // a unit acceleration of joint j, at rest and without gravity.
            for j in 0..ARM_JOINTS {
                let col = m.inverse_dynamics(&kin, &V3::zeros(), &unit(j), false);
                let diff = (col - mass.column(j)).amax();
                assert!(diff <= 1e-12 * scale, "q = {q}, column {j}: {diff}");
            }
        }
    }

    #[test]
    fn spd_inverse_inverts_and_refuses_what_is_not_positive_definite() {
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        for _ in 0..1000 {
            let b = M3::from_fn(|_, _| rng.random_range(-1.0..1.0));
            let a = b * b.transpose() + M3::identity() * 1e-3;
            let inv = spd_inverse(&a).expect("positive definite");
            let err = (inv * a - M3::identity()).amax();
            assert!(err < 1e-9 * a.amax() / 1e-3, "{err}");
        }
        let indefinite = M3::from_diagonal(&V3::new(1.0, -1.0, 1.0));
        assert_eq!(spd_inverse(&indefinite), None);
        assert_eq!(spd_inverse(&M3::from_element(f64::NAN)), None);
    }

    /// Total energy over `seconds` of free motion (no friction, no input) from `q0`
    /// with velocity `qd0`: returns (largest |E − E0|, largest kinetic energy).
    fn free_motion_energy_error(h: f64, seconds: f64, q0: V3, qd0: V3) -> (f64, f64) {
        let p = preset();
        let mut arm = Arm::new(
            &p.plant.model,
            [FrictionParams::NONE; ARM_JOINTS],
            q0.into(),
        )
        .expect("rrr-arm");
        arm.velocity = qd0;
        let e0 = arm.energy();
        let (mut worst, mut ke_max) = (0.0f64, 0.0f64);
        let steps = (seconds / h).round() as usize;
        for k in 0..steps {
            arm.step(&[0.0; ARM_JOINTS], h);
            if k % 10 != 9 {
                continue;
            }
            worst = worst.max((arm.energy() - e0).abs());
            let kin = arm.model.kinematics(&arm.position);
            ke_max = ke_max.max(arm.model.kinetic_energy(&kin, &arm.velocity));
        }
        (worst, ke_max)
    }

    #[test]
    fn total_energy_is_constant_without_friction_and_input() {
        // Released from the home pose with a push on every joint, the arm swings and
        // tumbles under gravity for 10 s. Relative drift: the largest |E(t) − E(0)| over
        // the largest kinetic energy of the run (a scale that does not depend on where
        // the potential's zero is).
        let home = V3::from([0.0, std::f64::consts::FRAC_PI_4, std::f64::consts::PI]);
        let push = V3::new(0.8, -0.5, 1.0);
        let (worst, ke) = free_motion_energy_error(1e-4, 10.0, home, push);
        let drift = worst / ke;
        eprintln!(
            "energy: largest |E - E0| = {worst:.3e} J over 10 s at h = 0.1 ms, largest \
             kinetic energy {ke:.3} J, relative drift {drift:.2e}"
        );
        assert!(ke > 1.0, "the arm must really move ({ke} J)");
        assert!(drift < 1e-3, "relative energy drift {drift:.3e}");
        // First order in h: halving the step halves the error, so it is integration
        // error, not a modelling error (which would not shrink with h).
        let (worst_half, _) = free_motion_energy_error(5e-5, 2.0, home, push);
        let (worst_full, _) = free_motion_energy_error(1e-4, 2.0, home, push);
        let order = (worst_full / worst_half).log2();
        eprintln!("energy error order in h: {order:.2}");
        assert!(
            order > 0.7,
            "energy error does not shrink with h: order {order:.2}"
        );
    }

    #[test]
    fn mdot_minus_2c_is_skew_symmetric_and_c_qdot_is_the_rnea_velocity_term() {
        let m = model();
        let mut rng = Pcg64Mcg::seed_from_u64(11);
        for _ in 0..200 {
            let q = random_v3(&mut rng, std::f64::consts::PI);
            let qd = random_v3(&mut rng, 2.0);
            let kin = m.kinematics(&q);
            let c = m.coriolis_matrix(&kin, &qd);
            // Ṁ along the motion, by central differences (test only).
            let eps = 1e-6;
            let m_dot = (m.mass_matrix(&m.kinematics(&(q + eps * qd)))
                - m.mass_matrix(&m.kinematics(&(q - eps * qd))))
                / (2.0 * eps);
            let n = m_dot - 2.0 * c;
            let sym = (n + n.transpose()).amax();
            assert!(
                sym <= 1e-6 * (m_dot.amax() + c.amax()),
                "q = {q}, qd = {qd}: |N + Nᵀ| = {sym}, N = {n}"
            );
            let coriolis = m.bias(&kin, &qd) - m.gravity_torque(&kin);
            let diff = (c * qd - coriolis).amax();
            assert!(diff <= 1e-12 * (coriolis.amax() + 1.0), "{diff}");
        }
    }

    #[test]
    fn gravity_at_the_zero_pose_matches_a_hand_calculation_from_the_dh_table() {
        // At θ = 0 with α = (π/2, 0, −π/2) (the PUMA's first three frames): frame 1 has
        // y up and z1 = −y0; frame 2 is frame 1 moved by a2 along x0; frame 3 is moved
        // by a3 along x0 and d3 along −y0, with y3 = y0 and z3 up. Shoulder and elbow
        // axes are both along −y0, through the origins of frames 1 and 2, so each
        // holding torque is g·Σ m·(x of the centre of mass − x of the axis), and the
        // waist (vertical axis) holds none.
        let p = preset();
        let config::PlantModel::RrrArm {
            link, gravity_m_s2, ..
        } = p.plant.model
        else {
            panic!("rrr-arm");
        };
        let x_c2 = link[1].dh_a_m + link[1].com_m[0];
        let x_c3 = link[1].dh_a_m + link[2].dh_a_m + link[2].com_m[0];
        let shoulder = gravity_m_s2 * (link[1].mass_kg * x_c2 + link[2].mass_kg * x_c3);
        let elbow = gravity_m_s2 * link[2].mass_kg * (x_c3 - link[1].dh_a_m);
        let m = model();
        let g = m.gravity_torque(&m.kinematics(&V3::zeros()));
        assert!(g[0].abs() < 1e-12, "{g}");
        assert!(
            (g[1] - shoulder).abs() < 1e-12 * shoulder,
            "{g} vs {shoulder}"
        );
        assert!((g[2] - elbow).abs() < 1e-12 * shoulder, "{g} vs {elbow}");
        // And the potential energy's zero-pose height of link 3's centre (z3 is up).
        let kin = m.kinematics(&V3::zeros());
        assert!((kin.com[2].z - link[2].com_m[2]).abs() < 1e-12);
    }

    #[test]
    fn gravity_torque_is_the_gradient_of_potential_energy() {
        let m = model();
        let mut rng = Pcg64Mcg::seed_from_u64(13);
        for _ in 0..200 {
            let q = random_v3(&mut rng, std::f64::consts::PI);
            let g = m.gravity_torque(&m.kinematics(&q));
            let eps = 1e-6;
            for j in 0..ARM_JOINTS {
                let up = m.potential_energy(&m.kinematics(&(q + eps * unit(j))));
                let down = m.potential_energy(&m.kinematics(&(q - eps * unit(j))));
                let grad = (up - down) / (2.0 * eps);
                assert!(
                    (grad - g[j]).abs() < 1e-6 * (1.0 + g.amax()),
                    "q = {q}, joint {j}: ∂V = {grad}, G = {}",
                    g[j]
                );
            }
        }
    }

    #[test]
    fn inverse_dynamics_of_forward_dynamics_returns_the_applied_torque() {
        let m = model();
        let mut rng = Pcg64Mcg::seed_from_u64(17);
        for _ in 0..500 {
            let q = random_v3(&mut rng, std::f64::consts::PI);
            let qd = random_v3(&mut rng, 2.0);
            let tau = random_v3(&mut rng, 100.0);
            let qdd = m.forward_dynamics(&q, &qd, &tau);
            let back = m.inverse_dynamics(&m.kinematics(&q), &qd, &qdd, true);
            assert!(
                (back - tau).amax() < 1e-10 * 100.0,
                "τ = {tau}, back {back}"
            );
        }
    }

    #[test]
    fn stuck_joints_stick_under_stiction_while_another_moves() {
        let p = preset();
        let mut friction = p.plant.friction;
        // Waist and elbow: a breakaway level no coupling torque of this motion reaches;
        // shoulder: the preset's friction, driven well past breakaway.
        friction[0].stiction = 500.0;
        friction[0].coulomb = 400.0;
        friction[2].stiction = 500.0;
        friction[2].coulomb = 400.0;
        let home = p.trajectory.home;
        let mut arm = Arm::new(
            &p.plant.model,
            [friction[0], friction[1], friction[2]],
            [home[0], home[1], home[2]],
        )
        .expect("rrr-arm");
        let g = arm
            .model
            .gravity_torque(&arm.model.kinematics(&arm.position));
        let gear = arm.model.gear();
        // Hold the shoulder's gravity and add 0.5 N·m at the motor (60 N·m at the
        // joint, three times its breakaway) for 0.2 s.
        let torque = [0.0, g[1] / gear[1] + 0.5, 0.0];
        for _ in 0..2000 {
            arm.step(&torque, 1e-4);
            assert_eq!(arm.velocity[0], 0.0);
            assert_eq!(arm.velocity[2], 0.0);
        }
        assert_eq!(arm.position[0], home[0]);
        assert_eq!(arm.position[2], home[2]);
        assert!(
            arm.position[1] - home[1] > 0.01,
            "{}",
            arm.position[1] - home[1]
        );
    }

    #[test]
    fn below_breakaway_nothing_moves_and_above_it_the_joint_slips() {
        let p = preset();
        let f = p.plant.friction;
        let home = p.trajectory.home;
        let start = [home[0], home[1], home[2]];
        let new = || Arm::new(&p.plant.model, [f[0], f[1], f[2]], start).expect("rrr-arm");
        let arm = new();
        let g = arm
            .model
            .gravity_torque(&arm.model.kinematics(&arm.position));
        let gear = arm.model.gear();
        for (level, moves) in [(0.95, false), (1.05, true)] {
            let mut arm = new();
            // Gravity held, plus a fraction of each joint's breakaway torque.
            let torque: [f64; ARM_JOINTS] =
                core::array::from_fn(|i| (g[i] + level * f[i].stiction) / gear[i]);
            for _ in 0..10_000 {
                arm.step(&torque, 1e-4);
            }
            for (i, start) in start.iter().enumerate() {
                let moved = arm.position[i] - start;
                if moves {
                    assert!(
                        moved > 1e-4,
                        "joint {i} at {level}× breakaway moved {moved}"
                    );
                } else {
                    assert_eq!(moved, 0.0, "joint {i} at {level}× breakaway");
                }
            }
        }
    }

    #[test]
    fn a_coasting_arm_comes_to_rest_without_chatter() {
        let p = preset();
        let f = p.plant.friction;
        let home = p.trajectory.home;
        let mut arm = Arm::new(
            &p.plant.model,
            [f[0], f[1], f[2]],
            [home[0], home[1], home[2]],
        )
        .expect("rrr-arm");
        arm.velocity = V3::new(0.3, -0.2, 0.25);
        let kin = arm.model.kinematics(&arm.position);
        let hold = arm
            .model
            .gravity_torque(&kin)
            .component_div(&arm.model.gear());
        let hold = [hold[0], hold[1], hold[2]];
        let mut reversals = [0usize; ARM_JOINTS];
        for _ in 0..20_000 {
            let before = arm.velocity;
            arm.step(&hold, 1e-4);
            for i in 0..ARM_JOINTS {
                if before[i] * arm.velocity[i] < 0.0 {
                    reversals[i] += 1;
                }
            }
        }
        assert_eq!(arm.velocity, V3::zeros(), "still moving after 2 s");
        // Coupling and the gravity change along the way may turn a joint once; an
        // explicit friction scheme would flip its sign every step near zero.
        assert!(reversals.iter().all(|&r| r <= 2), "{reversals:?}");
    }

    #[test]
    fn tdc_stability_bound_holds_along_the_preset_trajectory() {
        // Every joint follows home_i + p(t) with the same p(t), |p| ≤ A (eq. 32), so
        // the segment home + p·(1, 1, 1), p ∈ [−A, A], contains the whole trajectory.
        let p = preset();
        let m = ArmModel::new(&p.plant.model).expect("rrr-arm");
        let a = p.trajectory.amplitude;
        let home = p.trajectory.home;
        let n = 2001;
        let range = m.command_inertia_range((0..n).map(|k| {
            let s = -a + 2.0 * a * k as f64 / (n - 1) as f64;
            [home[0] + s, home[1] + s, home[2] + s]
        }));
        for (i, (lo, hi)) in range.iter().enumerate() {
            let mbar = p.controller.joint[i].mbar;
            let worst = (1.0 - mbar / lo).abs().max((1.0 - mbar / hi).abs());
            eprintln!(
                "joint {i}: M_ii in [{lo:.5}, {hi:.5}] N·m/(rad/s²), M̄ = {mbar}, \
                 M̄/M_ii in [{:.3}, {:.3}], max |1 − M̄/M_ii| = {worst:.3}",
                mbar / hi,
                mbar / lo
            );
            assert!(worst < 1.0, "joint {i}: |1 − M̄/M_ii| reaches {worst}");
        }
    }

    #[test]
    fn the_backlash_dead_band_is_measured_as_the_keys_width() {
        // No gravity, no friction, the arm at rest: only the waist is compliant, with
        // a dead band b. The rotor starts at one flank (δ = −b/2) and is pushed by a
        // small motor torque; the link must not move until the rotor has crossed the
        // whole band, and must move once it has.
        let source = Source::embedded("faraman-at2").expect("embedded preset");
        let p = config::load(&source, &["plant.rrr_arm.gravity_m_s2=0.0".to_owned()])
            .unwrap_or_else(|e| panic!("{e}"));
        let home = p.trajectory.home;
        for band in [0.002, 0.01] {
            let t = Transmission {
                stiffness: [1e4, 0.0, 0.0],
                damping: [10.0, 0.0, 0.0],
                half_backlash: [0.5 * band, 0.0, 0.0],
                motor_friction: [FrictionParams::NONE; ARM_JOINTS],
            };
            let mut arm = Arm::new(
                &p.plant.model,
                [FrictionParams::NONE; ARM_JOINTS],
                [home[0], home[1], home[2]],
            )
            .expect("rrr-arm")
            .with_transmission(t);
            arm.motor_position[0] = arm.position[0] - 0.5 * band;
            let start = arm.motor_position[0];
            let mut travel = None;
            for _ in 0..200_000 {
                arm.step(&[0.002, 0.0, 0.0], 1e-4);
                if arm.velocity[0] != 0.0 {
                    travel = Some(arm.motor_position[0] - start);
                    break;
                }
            }
            let travel = travel.expect("the link never moved");
            assert!(
                (travel - band).abs() < 0.01 * band,
                "band {band} rad: the rotor travelled {travel} rad before the link moved"
            );
        }
        // The band's torque law itself: zero inside, spring beyond, from either flank.
        let t = Transmission {
            stiffness: [100.0; ARM_JOINTS],
            damping: [0.0; ARM_JOINTS],
            half_backlash: [0.01; ARM_JOINTS],
            motor_friction: [FrictionParams::NONE; ARM_JOINTS],
        };
        assert_eq!(t.torque(0, 0.0099, 0.0), 0.0);
        assert_eq!(t.torque(0, -0.0099, 0.0), 0.0);
        assert!((t.torque(0, 0.02, 0.0) - 1.0).abs() < 1e-12);
        assert!((t.torque(0, -0.02, 0.0) + 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_compliant_joint_holds_the_link_where_its_spring_balances_gravity() {
        // The arm at rest on its compliant gears with the motors holding gravity: the
        // rotors sit G/k beyond the links and nothing moves (the start-up equilibrium
        // of `with_transmission`), and the encoders read the rotors.
        let p = preset();
        let home = p.trajectory.home;
        let k = [2e4, 2e4, 1e4];
        let t = Transmission {
            stiffness: k,
            damping: [20.0; ARM_JOINTS],
            half_backlash: [0.0; ARM_JOINTS],
            motor_friction: [FrictionParams::NONE; ARM_JOINTS],
        };
        let mut arm = Arm::new(
            &p.plant.model,
            [FrictionParams::NONE; ARM_JOINTS],
            [home[0], home[1], home[2]],
        )
        .expect("rrr-arm")
        .with_transmission(t);
        let g = arm
            .model
            .gravity_torque(&arm.model.kinematics(&arm.position));
        let hold = g.component_div(&arm.model.gear());
        for i in 0..ARM_JOINTS {
            let deflection = arm.encoder_position()[i] - arm.position[i];
            assert!(
                (deflection - g[i] / k[i]).abs() < 1e-12,
                "joint {i}: {deflection}"
            );
        }
        let before = arm.position;
        for _ in 0..1000 {
            arm.step(&[hold[0], hold[1], hold[2]], 1e-4);
        }
        let drift = (arm.position - before).amax();
        assert!(drift < 1e-9, "{drift}");
    }
}
