//! Single-axis plants: the 1-DOF arm of section 3.2 and the JTM10 linear motor.
//!
//! Both are `J·ẍ = g·u − b·ẋ − G(x) − F_f(ẋ)`:
//! - 1-DOF arm: J = m·l², g = 1 (u is the joint torque), b = 0, G = m·g₀·l·sin x;
//! - JTM10, eq. (25) multiplied by K_T/R_i: J = M, g = K_T/R_i (u is the voltage),
//!   b = K_T·K_E/R_i (back-EMF damping), G = 0.

use config::{FrictionParams, PlantModel};

use crate::friction;

#[derive(Debug, Clone, Copy)]
pub struct OneDof {
    inertia: f64,
    input_gain: f64,
    damping: f64,
    gravity_moment: f64,
    friction: FrictionParams,
    pub position: f64,
    pub velocity: f64,
}

impl OneDof {
    pub fn new(model: &PlantModel, friction: FrictionParams, position: f64) -> Option<Self> {
        let (inertia, input_gain, damping, gravity_moment) = match *model {
            PlantModel::Pendulum {
                mass_kg,
                length_m,
                gravity_m_s2,
            } => (
                mass_kg * length_m * length_m,
                1.0,
                0.0,
                mass_kg * gravity_m_s2 * length_m,
            ),
            PlantModel::Jtm10 {
                mass_kg,
                force_constant_n_per_a,
                resistance_ohm,
                back_emf_v_s_per_m,
            } => (
                mass_kg,
                force_constant_n_per_a / resistance_ohm,
                force_constant_n_per_a * back_emf_v_s_per_m / resistance_ohm,
                0.0,
            ),
            #[allow(unreachable_patterns)]
            _ => return None,
        };
        Some(Self {
            inertia,
            input_gain,
            damping,
            gravity_moment,
            friction,
            position,
            velocity: 0.0,
        })
    }

    /// Advances by one integrator step `h` under command `u`.
    pub fn step(&mut self, u: f64, h: f64) {
        let gravity = self.gravity_moment * self.position.sin();
        let force = self.input_gain * u - self.damping * self.velocity - gravity;
        // Back-EMF damping is folded into the explicit force here; its time constant
        // (J/b ≈ 0.18 s for the JTM10) is far above the step, so explicit is exact
        // enough and keeps the friction solver's viscous term for mechanical viscosity.
        self.velocity =
            friction::step_velocity(&self.friction, self.inertia, self.velocity, force, h);
        self.position += h * self.velocity;
    }

    /// Force (or torque) per unit of command: K_T/R_i for the JTM10, 1 for the arm.
    pub fn input_gain(&self) -> f64 {
        self.input_gain
    }

    pub fn friction(&self) -> FrictionParams {
        self.friction
    }

    pub fn friction_mut(&mut self) -> &mut FrictionParams {
        &mut self.friction
    }
}
