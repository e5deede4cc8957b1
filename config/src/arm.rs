//! The spatial RRR arm's rigid-body model (the "rrr-arm" plant, standing in for the
//! Faraman-AT2 of section 4.2): kinematics, RNEA, the mass matrix. It lives here, with
//! the validated parameters it is built from, because two sides need it: plant-sim
//! integrates the arm with it (`plant_sim::arm`, which re-exports it), and validation
//! checks M̄ against the TDC stability bound ‖I − M(θ)⁻¹·M̄‖ < 1 over the envelope's
//! positions with it, at load and for every parameter set online.
//!
//! Link geometry follows the standard Denavit-Hartenberg convention (see
//! `plant_sim::arm` for the equation of motion and the integration); everything is
//! evaluated in the base frame on fixed-size `nalgebra` types, without heap allocation.

use nalgebra::{Matrix3, Vector3};

use crate::{ARM_JOINTS, PlantModel};

type V3 = Vector3<f64>;
type M3 = Matrix3<f64>;

/// The arm's constant parameters, as the dynamics use them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmModel {
    dh_a: [f64; ARM_JOINTS],
    dh_d: [f64; ARM_JOINTS],
    cos_alpha: [f64; ARM_JOINTS],
    sin_alpha: [f64; ARM_JOINTS],
    offset: [f64; ARM_JOINTS],
    mass: [f64; ARM_JOINTS],
    com: [V3; ARM_JOINTS],
    inertia: [M3; ARM_JOINTS],
    /// Gravity's acceleration vector in the base frame, m/s².
    gravity: V3,
    /// Gear ratio per joint.
    gear: V3,
    /// g² · J_m per joint, kg·m² at the joint.
    rotor: V3,
}

/// Where the links are at one configuration, in the base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematics {
    /// `axis[i]`: unit axis z_(i−1) of joint i, fixed in link i−1 (the base for i = 0).
    pub axis: [V3; ARM_JOINTS],
    /// `origin[i]`: origin of frame i−1, a point on `axis[i]`; `origin[3]` is the
    /// origin of frame 3 (the wrist centre for PUMA geometry).
    pub origin: [V3; ARM_JOINTS + 1],
    /// Centre of mass of link i.
    pub com: [V3; ARM_JOINTS],
    /// Inertia tensor of link i about its centre of mass, in base axes.
    pub inertia: [M3; ARM_JOINTS],
}

impl ArmModel {
    /// The model of a validated `PlantModel::RrrArm`; `None` for any other model.
    pub fn new(model: &PlantModel) -> Option<Self> {
        let PlantModel::RrrArm {
            gear_ratio,
            gravity_m_s2,
            link,
            motor_inertia_kg_m2,
            ..
        } = *model
        else {
            return None;
        };
        let mut m = Self {
            dh_a: [0.0; ARM_JOINTS],
            dh_d: [0.0; ARM_JOINTS],
            cos_alpha: [1.0; ARM_JOINTS],
            sin_alpha: [0.0; ARM_JOINTS],
            offset: [0.0; ARM_JOINTS],
            mass: [0.0; ARM_JOINTS],
            com: [V3::zeros(); ARM_JOINTS],
            inertia: [M3::zeros(); ARM_JOINTS],
            gravity: V3::new(0.0, 0.0, -gravity_m_s2),
            gear: V3::from(gear_ratio),
            rotor: V3::zeros(),
        };
        for (i, l) in link.iter().enumerate() {
            m.dh_a[i] = l.dh_a_m;
            m.dh_d[i] = l.dh_d_m;
            (m.sin_alpha[i], m.cos_alpha[i]) = l.dh_alpha_rad.sin_cos();
            m.offset[i] = l.dh_theta_offset_rad;
            m.mass[i] = l.mass_kg;
            m.com[i] = V3::from(l.com_m);
            let t = &l.inertia_kg_m2;
            // Symmetrized: validation allowed rounding-level asymmetry.
            m.inertia[i] = M3::from_fn(|r, c| 0.5 * (t[r][c] + t[c][r]));
            m.rotor[i] = gear_ratio[i] * gear_ratio[i] * motor_inertia_kg_m2[i];
        }
        Some(m)
    }

    /// Gear ratio per joint.
    pub fn gear(&self) -> V3 {
        self.gear
    }

    /// Reflected rotor inertia g²·J_m per joint, kg·m² at the joint.
    pub fn rotor_inertia(&self) -> V3 {
        self.rotor
    }

    /// Forward kinematics of every link frame at joint angles `q`.
    pub fn kinematics(&self, q: &V3) -> Kinematics {
        let mut rot = M3::identity();
        let mut pos = V3::zeros();
        let mut k = Kinematics {
            axis: [V3::zeros(); ARM_JOINTS],
            origin: [V3::zeros(); ARM_JOINTS + 1],
            com: [V3::zeros(); ARM_JOINTS],
            inertia: [M3::zeros(); ARM_JOINTS],
        };
        for i in 0..ARM_JOINTS {
            k.axis[i] = rot.column(2).into_owned();
            k.origin[i] = pos;
            let (st, ct) = (q[i] + self.offset[i]).sin_cos();
            let (sa, ca) = (self.sin_alpha[i], self.cos_alpha[i]);
            // Rot_z(θ)·Rot_x(α) and the origin of frame i in frame i−1.
            #[rustfmt::skip]
            let local = M3::new(
                ct, -st * ca,  st * sa,
                st,  ct * ca, -ct * sa,
                0.0,      sa,       ca,
            );
            let p = V3::new(self.dh_a[i] * ct, self.dh_a[i] * st, self.dh_d[i]);
            pos += rot * p;
            rot *= local;
            k.com[i] = pos + rot * self.com[i];
            k.inertia[i] = rot * self.inertia[i] * rot.transpose();
        }
        k.origin[ARM_JOINTS] = pos;
        k
    }

    /// Joint torques (at the joint, N·m) that produce accelerations `qdd` at `(q, qd)`
    /// by recursive Newton-Euler, the rotor inertias included; gravity if `gravity`.
    pub fn inverse_dynamics(&self, kin: &Kinematics, qd: &V3, qdd: &V3, gravity: bool) -> V3 {
        self.rnea(kin, qd, qdd, gravity) + self.rotor.component_mul(qdd)
    }

    /// RNEA of the links alone (no rotors), in the base frame.
    fn rnea(&self, kin: &Kinematics, qd: &V3, qdd: &V3, gravity: bool) -> V3 {
        let mut w = V3::zeros();
        let mut wd = V3::zeros();
        // Acceleration of origin[i] as a point of link i; the base "accelerates up" at
        // g so that gravity acts on every link.
        let mut a_o = if gravity { -self.gravity } else { V3::zeros() };
        let mut force = [V3::zeros(); ARM_JOINTS];
        let mut moment = [V3::zeros(); ARM_JOINTS];
        for i in 0..ARM_JOINTS {
            let z = kin.axis[i];
            let spin = z * qd[i];
            wd += z * qdd[i] + w.cross(&spin);
            w += spin;
            let rc = kin.com[i] - kin.origin[i];
            let r = kin.origin[i + 1] - kin.origin[i];
            let a_c = a_o + wd.cross(&rc) + w.cross(&w.cross(&rc));
            a_o += wd.cross(&r) + w.cross(&w.cross(&r));
            let inertia = &kin.inertia[i];
            force[i] = self.mass[i] * a_c;
            moment[i] = inertia * wd + w.cross(&(inertia * w));
        }
        let mut tau = V3::zeros();
        let mut f = V3::zeros();
        let mut n = V3::zeros();
        for i in (0..ARM_JOINTS).rev() {
            // n: the moment link i−1 exerts on link i, about origin[i].
            let rc = kin.com[i] - kin.origin[i];
            let r = kin.origin[i + 1] - kin.origin[i];
            n = moment[i] + rc.cross(&force[i]) + n + r.cross(&f);
            f += force[i];
            tau[i] = kin.axis[i].dot(&n);
        }
        tau
    }

    /// `C(θ, θ̇)·θ̇ + G(θ)`, the joint torque needed at zero acceleration.
    pub fn bias(&self, kin: &Kinematics, qd: &V3) -> V3 {
        self.rnea(kin, qd, &V3::zeros(), true)
    }

    /// Gravity torques G(θ) = ∂V/∂θ.
    pub fn gravity_torque(&self, kin: &Kinematics) -> V3 {
        self.rnea(kin, &V3::zeros(), &V3::zeros(), true)
    }

    /// Linear (`jv`) and angular (`jw`) Jacobians of link k's centre of mass.
    fn link_jacobians(&self, kin: &Kinematics, k: usize) -> (M3, M3) {
        let mut jv = M3::zeros();
        let mut jw = M3::zeros();
        for j in 0..=k {
            let z = kin.axis[j];
            jv.set_column(j, &z.cross(&(kin.com[k] - kin.origin[j])));
            jw.set_column(j, &z);
        }
        (jv, jw)
    }

    /// The joint-space inertia matrix M(θ) + G_r (rotors included), kg·m²:
    /// `M_ij = Σ_(k ≥ i,j) m_k·J_v,k,i·J_v,k,j + z_i·I_k·z_j`, the columns of link k's
    /// Jacobians being `J_v,k,j = z_j × (c_k − o_j)` and `J_ω,k,j = z_j` for j ≤ k.
    pub fn mass_matrix(&self, kin: &Kinematics) -> M3 {
        let mut m = M3::from_diagonal(&self.rotor);
        for k in 0..ARM_JOINTS {
            let mut jv = [V3::zeros(); ARM_JOINTS];
            let mut iz = [V3::zeros(); ARM_JOINTS];
            for j in 0..=k {
                jv[j] = kin.axis[j].cross(&(kin.com[k] - kin.origin[j]));
                iz[j] = kin.inertia[k] * kin.axis[j];
            }
            for j in 0..=k {
                for i in 0..=j {
                    m[(i, j)] += self.mass[k] * jv[i].dot(&jv[j]) + kin.axis[i].dot(&iz[j]);
                }
            }
        }
        for j in 0..ARM_JOINTS {
            for i in 0..j {
                m[(j, i)] = m[(i, j)];
            }
        }
        m
    }

    /// The Coriolis/centrifugal matrix C(θ, θ̇) of the factorization
    /// `C = Σ_k m_k J_v,kᵀ J̇_v,k + J_ω,kᵀ I_k J̇_ω,k + J_ω,kᵀ [ω_k]× I_k J_ω,k`, for
    /// which C·θ̇ is the RNEA's velocity term and Ṁ − 2C is skew-symmetric.
    pub fn coriolis_matrix(&self, kin: &Kinematics, qd: &V3) -> M3 {
        // Angular velocity of each link and velocity of each frame origin.
        let mut w = [V3::zeros(); ARM_JOINTS];
        let mut v_o = [V3::zeros(); ARM_JOINTS + 1];
        let mut v_c = [V3::zeros(); ARM_JOINTS];
        let mut w_prev = V3::zeros();
        for i in 0..ARM_JOINTS {
            w[i] = w_prev + kin.axis[i] * qd[i];
            v_c[i] = v_o[i] + w[i].cross(&(kin.com[i] - kin.origin[i]));
            v_o[i + 1] = v_o[i] + w[i].cross(&(kin.origin[i + 1] - kin.origin[i]));
            w_prev = w[i];
        }
        // Rate of each joint axis: axis[j] is fixed in link j−1.
        let mut z_dot = [V3::zeros(); ARM_JOINTS];
        for j in 1..ARM_JOINTS {
            z_dot[j] = w[j - 1].cross(&kin.axis[j]);
        }
        let mut c = M3::zeros();
        for k in 0..ARM_JOINTS {
            let (jv, jw) = self.link_jacobians(kin, k);
            let mut jv_dot = M3::zeros();
            let mut jw_dot = M3::zeros();
            for j in 0..=k {
                let z = kin.axis[j];
                let col =
                    z_dot[j].cross(&(kin.com[k] - kin.origin[j])) + z.cross(&(v_c[k] - v_o[j]));
                jv_dot.set_column(j, &col);
                jw_dot.set_column(j, &z_dot[j]);
            }
            let inertia = &kin.inertia[k];
            c += self.mass[k] * jv.tr_mul(&jv_dot)
                + jw.tr_mul(&(inertia * jw_dot))
                + jw.tr_mul(&(w[k].cross_matrix() * inertia * jw));
        }
        c
    }

    /// Potential energy of the links in gravity, J (zero at the base's height).
    pub fn potential_energy(&self, kin: &Kinematics) -> f64 {
        (0..ARM_JOINTS)
            .map(|k| -self.mass[k] * self.gravity.dot(&kin.com[k]))
            .sum()
    }

    /// Kinetic energy of links and rotors, J.
    pub fn kinetic_energy(&self, kin: &Kinematics, qd: &V3) -> f64 {
        0.5 * qd.dot(&(self.mass_matrix(kin) * qd))
    }

    /// Joint accelerations under joint torques `tau` (N·m at the joints), without
    /// friction: the solution of (M + G_r) θ̈ = τ − C θ̇ − G.
    pub fn forward_dynamics(&self, q: &V3, qd: &V3, tau: &V3) -> V3 {
        let kin = self.kinematics(q);
        let rhs = tau - self.bias(&kin, qd);
        match spd_inverse(&self.mass_matrix(&kin)) {
            Some(w) => w * rhs,
            // Unreachable for a validated model (rotor inertias are positive).
            None => V3::zeros(),
        }
    }

    /// The inertia the command sees on each joint at `q`: `M_ii(θ)/g + g·J_m`, motor
    /// N·m per joint rad/s², the M of the TDC stability bound |1 − M̄_i/M_ii| < 1.
    pub fn command_inertia(&self, q: &V3) -> V3 {
        self.mass_matrix(&self.kinematics(q))
            .diagonal()
            .component_div(&self.gear)
    }

    /// Smallest and largest [`Self::command_inertia`] per joint over `configs`.
    pub fn command_inertia_range<I>(&self, configs: I) -> [(f64, f64); ARM_JOINTS]
    where
        I: IntoIterator<Item = [f64; ARM_JOINTS]>,
    {
        let mut range = [(f64::INFINITY, f64::NEG_INFINITY); ARM_JOINTS];
        for q in configs {
            let m = self.command_inertia(&V3::from(q));
            for (r, mi) in range.iter_mut().zip(m.iter()) {
                *r = (r.0.min(*mi), r.1.max(*mi));
            }
        }
        range
    }
}

/// The inverse of a symmetric positive definite 3×3 matrix by its Cholesky factor
/// `A = L·Lᵀ`: `A⁻¹ = L⁻ᵀ·L⁻¹`. `None` if `A` is not positive definite. Unrolled: this
/// runs ten times per control period.
pub fn spd_inverse(a: &M3) -> Option<M3> {
    let l00 = a[(0, 0)].sqrt();
    let l10 = a[(1, 0)] / l00;
    let l20 = a[(2, 0)] / l00;
    let d1 = a[(1, 1)] - l10 * l10;
    let l11 = d1.sqrt();
    let l21 = (a[(2, 1)] - l20 * l10) / l11;
    let d2 = a[(2, 2)] - l20 * l20 - l21 * l21;
    let l22 = d2.sqrt();
    // NaN-safe: `!(x > 0)` also refuses NaN.
    if !(a[(0, 0)] > 0.0 && d1 > 0.0 && d2 > 0.0) {
        return None;
    }
    // L⁻¹, lower triangular.
    let i00 = 1.0 / l00;
    let i11 = 1.0 / l11;
    let i22 = 1.0 / l22;
    let i10 = -l10 * i00 * i11;
    let i21 = -l21 * i11 * i22;
    let i20 = -(l20 * i00 + l21 * i10) * i22;
    #[rustfmt::skip]
    let inv_l = M3::new(
        i00, 0.0, 0.0,
        i10, i11, 0.0,
        i20, i21, i22,
    );
    Some(inv_l.tr_mul(&inv_l))
}

impl ArmModel {
    /// ‖I − M_c(θ)⁻¹·M̄‖₂ at `q`, the TDC stability bound's norm (it must stay below 1):
    /// M_c = diag(1/g)·(M(θ) + G_r) is the inertia the command sees (motor N·m per joint
    /// rad/s²) and M̄ = diag(`mbar`), in the command's units. Infinite where M is not
    /// positive definite (never, for a validated model).
    pub fn tdc_bound(&self, q: &[f64; ARM_JOINTS], mbar: &[f64; ARM_JOINTS]) -> f64 {
        let m = self.mass_matrix(&self.kinematics(&V3::from(*q)));
        let Some(w) = spd_inverse(&m) else {
            return f64::INFINITY;
        };
        let d = M3::from_diagonal(&self.gear.component_mul(&V3::from(*mbar)));
        (M3::identity() - w * d).singular_values().max()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tdc_bound_is_zero_at_mbar_equal_to_m_and_one_at_zero_mbar() {
        let source = crate::Source::embedded("faraman-at2").expect("embedded");
        let p = crate::load(&source, &[]).expect("preset");
        let m = ArmModel::new(&p.plant.model).expect("rrr-arm");
        let q = p.trajectory.home;
        let q = [q[0], q[1], q[2]];
        // M̄ = 0 leaves I: norm 1 exactly, the edge of the bound.
        assert!((m.tdc_bound(&q, &[0.0; 3]) - 1.0).abs() < 1e-12);
        // A diagonal M equal to M̄ leaves only the coupling: well inside.
        let mc = m.command_inertia(&V3::from(q));
        let inside = m.tdc_bound(&q, &[mc[0], mc[1], mc[2]]);
        assert!(inside < 0.5, "{inside}");
        // Three times M on every joint: outside (|1 − 3| = 2 on the diagonal alone).
        let outside = m.tdc_bound(&q, &[3.0 * mc[0], 3.0 * mc[1], 3.0 * mc[2]]);
        assert!(outside > 1.5, "{outside}");
    }
}
