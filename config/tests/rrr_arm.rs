//! The "rrr-arm" model's schema and validation: the Faraman-AT2 preset loads, and each
//! mistake a person can make in it is refused naming the file, the key, the value and
//! what is allowed.

use config::{ConfigError, PlantModel, Source};

fn load(overrides: &[&str]) -> Result<config::Preset, ConfigError> {
    let source = Source::embedded("faraman-at2").expect("embedded preset");
    let overrides: Vec<String> = overrides.iter().map(|s| (*s).to_owned()).collect();
    config::load(&source, &overrides)
}

/// The error's text, which must mention every one of `parts`.
fn refused(overrides: &[&str], parts: &[&str]) {
    let msg = match load(overrides) {
        Ok(_) => panic!("{overrides:?} was accepted"),
        Err(e) => e.to_string(),
    };
    for p in parts {
        assert!(
            msg.contains(p),
            "{overrides:?}: {msg:?} does not mention {p:?}"
        );
    }
}

#[test]
fn the_faraman_preset_is_a_three_joint_geared_arm_in_torque_mode() {
    let p = load(&[]).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(p.axes(), 3);
    assert_eq!(p.drive.mode, hal::CommandMode::Torque);
    let PlantModel::RrrArm {
        gear_ratio,
        motor_continuous_torque_n_m,
        ..
    } = p.plant.model
    else {
        panic!("{:?}", p.plant.model);
    };
    assert_eq!(gear_ratio, [120.0; 3]);
    // The paper's M̄ (eq. 33) and K_GE (eq. 34), K_D = 20, K_P = 100.
    let mbar: Vec<f64> = p.controller.joint[..3].iter().map(|j| j.mbar).collect();
    let k_ge: Vec<f64> = p.controller.joint[..3].iter().map(|j| j.k_ge).collect();
    assert_eq!(mbar, [0.031, 0.024, 0.0192]);
    assert_eq!(k_ge, [50.0, 45.0, 71.5]);
    assert!(
        p.controller.joint[..3]
            .iter()
            .all(|j| j.k_d == 20.0 && j.k_p == 100.0)
    );
    // The drive's peak limit is at least the continuous rating of section 4.2.
    assert_eq!(motor_continuous_torque_n_m, [0.637, 0.637, 0.319]);
    for i in 0..3 {
        assert!(p.drive.axis[i].command_limit >= motor_continuous_torque_n_m[i]);
    }
    // M depends on the configuration: no constant inertia for the bound.
    assert_eq!(p.plant.model.command_inertia(), None);
}

#[test]
fn an_unknown_arm_key_is_refused_by_name() {
    refused(
        &["plant.rrr_arm.motor_inertia=1e-4"],
        &[
            "<embedded faraman-at2>",
            "plant.rrr_arm",
            "unknown field `motor_inertia`",
        ],
    );
    refused(
        &["plant.rrr_arm.link.1.mass=17.4"],
        &["plant.rrr_arm.link", "unknown field `mass`", "mass_kg"],
    );
}

#[test]
fn a_gear_ratio_that_disagrees_with_the_encoder_axis_is_refused() {
    refused(
        &["plant.rrr_arm.gear_ratio=[120.0, 100.0, 120.0]"],
        &[
            "plant.rrr_arm.gear_ratio[1]",
            "= 100",
            "drive.axis[1].gear_ratio = 120",
        ],
    );
}

#[test]
fn an_inertia_tensor_no_rigid_body_can_have_is_refused() {
    // Corke's forearm tensor as published: 0.086 > 0.066 + 0.0125.
    refused(
        &[
            "plant.rrr_arm.link.2.inertia_kg_m2=[[0.066, 0.0, 0.0], [0.0, 0.086, 0.0], [0.0, 0.0, 0.0125]]",
        ],
        &[
            "plant.rrr_arm.link[2].inertia_kg_m2",
            "0.086",
            "triangle inequality",
        ],
    );
    // Asymmetric, and negative definite.
    refused(
        &[
            "plant.rrr_arm.link.1.inertia_kg_m2=[[0.13, 0.1, 0.0], [0.0, 0.524, 0.0], [0.0, 0.0, 0.539]]",
        ],
        &["plant.rrr_arm.link[1].inertia_kg_m2", "symmetric"],
    );
    refused(
        &[
            "plant.rrr_arm.link.1.inertia_kg_m2=[[-0.13, 0.0, 0.0], [0.0, 0.524, 0.0], [0.0, 0.0, 0.539]]",
        ],
        &[
            "plant.rrr_arm.link[1].inertia_kg_m2",
            "positive semi-definite",
        ],
    );
    // A tensor row of the wrong length is a schema error that names the key.
    refused(
        &["plant.rrr_arm.link.1.inertia_kg_m2=[[0.13, 0.0], [0.0, 0.524, 0.0], [0.0, 0.0, 0.539]]"],
        &["plant.rrr_arm.link", "inertia_kg_m2"],
    );
}

#[test]
fn each_out_of_range_arm_value_is_refused_by_key_and_value() {
    refused(
        &["plant.rrr_arm.motor_inertia_kg_m2=[200e-6, 0.0, 200e-6]"],
        &["plant.rrr_arm.motor_inertia_kg_m2[1]", "= 0", "(0, 1)"],
    );
    refused(
        &["plant.rrr_arm.link.1.mass_kg=-17.4"],
        &["plant.rrr_arm.link[1].mass_kg", "-17.4"],
    );
    refused(
        &["plant.rrr_arm.gravity_m_s2=-9.81"],
        &["plant.rrr_arm.gravity_m_s2", "-9.81"],
    );
    refused(
        &["drive.axis.2.command_limit=0.2"],
        &["drive.axis[2].command_limit", "0.2", "continuous", "0.319"],
    );
}

#[test]
fn the_arm_needs_three_links_three_rotary_axes_and_torque_mode() {
    refused(
        &["plant.rrr_arm.link=[]"],
        &["plant.rrr_arm.link", "0 tables", "exactly 3"],
    );
    refused(
        &["drive.mode=\"voltage\""],
        &["drive.mode", "voltage", "torque"],
    );
    refused(
        &[
            "plant.model=\"rrr-arm\"",
            "plant.rrr_arm.gravity_m_s2=9.81",
            "drive.axis=[]",
        ],
        &["drive.axis"],
    );
}
