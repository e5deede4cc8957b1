//! The one table of the laws, the keys of TDCNTSM, TDCGS's stick detector and the watch
//! on the time-delay estimate, and the TDC stability bound on the arm: each mistake is
//! refused naming the file, the key, the value and what is allowed, at load and online.

use config::tunable::Tunable;
use config::{LawKind, Source};

fn load(name: &str, overrides: &[&str]) -> Result<config::Preset, config::ConfigError> {
    let source = Source::embedded(name).expect("embedded preset");
    let overrides: Vec<String> = overrides.iter().map(|s| (*s).to_owned()).collect();
    config::load(&source, &overrides)
}

fn refused(name: &str, overrides: &[&str], parts: &[&str]) -> String {
    let msg = match load(name, overrides) {
        Ok(_) => panic!("{name} {overrides:?} was accepted"),
        Err(e) => e.to_string(),
    };
    for p in parts {
        assert!(
            msg.contains(p),
            "{overrides:?}: {msg:?} does not mention {p:?}"
        );
    }
    msg
}

#[test]
fn the_law_table_parses_every_name_it_lists_and_refuses_others_listing_them() {
    use clap::ValueEnum as _;
    for law in LawKind::ALL {
        assert_eq!(LawKind::parse(law.name()), Some(law));
        assert_eq!(law.name().parse::<LawKind>(), Ok(law));
        assert!(LawKind::allowed().contains(&format!("\"{}\"", law.name())));
        let pv = law.to_possible_value().expect("a value");
        assert_eq!(pv.get_name(), law.name());
    }
    assert_eq!(LawKind::value_variants(), LawKind::ALL);
    let e = "pid".parse::<LawKind>().unwrap_err().to_string();
    assert!(e.contains("\"pid\"") && e.contains("\"tdcntsm\""), "{e}");
    let msg = refused("pendulum", &["controller.law=\"pid\""], &["controller.law"]);
    assert!(msg.contains(&LawKind::allowed()), "{msg}");
    // Every preset runs every law, each with the gains it needs; only TDCSA's are
    // missing where the paper gives none (the 3-DOF arm), and that refusal names them.
    for (name, _) in config::EMBEDDED {
        for law in LawKind::ALL {
            let runs = {
                let p = load(name, &[]).unwrap();
                (0..p.axes()).all(|j| law.runs_with(&p.controller.joint[j]))
            };
            match load(name, &[&format!("controller.law=\"{law}\"")]) {
                Ok(_) => assert!(runs, "{name} runs {law}, runs_with says not"),
                Err(e) if law == LawKind::Tdcsa && name.starts_with("faraman-at2") => {
                    assert!(e.to_string().contains("k_sa"), "{e}");
                    assert!(!runs, "{name}: runs_with says {law} runs");
                }
                Err(e) => panic!("{name} under {law}: {e}"),
            }
        }
    }
}

#[test]
fn tdcntsm_gains_are_checked_by_key_and_required_by_the_law() {
    let law = "controller.law=\"tdcntsm\"";
    for (set, parts) in [
        (
            "controller.joint.0.ntsm_gamma=2.0",
            &["ntsm_gamma", "= 2", "(1, 2)"][..],
        ),
        (
            "controller.joint.0.ntsm_gamma=1.0",
            &["ntsm_gamma", "= 1", "(1, 2)"],
        ),
        (
            "controller.joint.0.ntsm_beta=0.0",
            &["ntsm_beta", "= 0", "> 0"],
        ),
        ("controller.joint.0.ntsm_k=-1.0", &["ntsm_k", "= -1", "≥ 0"]),
        (
            "controller.joint.0.ntsm_phi=0.0",
            &["ntsm_phi", "= 0", "> 0"],
        ),
        ("controller.joint.0.ntsm_phi=nan", &["ntsm_phi", "NaN"]),
    ] {
        refused("pendulum", &[law, set], parts);
    }
    // Without its gains the law does not load; the other laws do not need them.
    let source = Source::embedded("pendulum").unwrap();
    let text = source
        .text
        .lines()
        .filter(|l| !l.starts_with("ntsm_"))
        .collect::<Vec<_>>()
        .join("\n");
    let bare = Source {
        label: "bare.toml".into(),
        text,
    };
    let e = config::load(&bare, &[law.to_owned()])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("bare.toml")
            && e.contains("controller.joint[0].ntsm_beta")
            && e.contains("missing"),
        "{e}"
    );
    assert!(config::load(&bare, &["controller.law=\"tdcge\"".to_owned()]).is_ok());
}

#[test]
fn the_stick_detector_and_the_tde_watch_are_checked_by_key() {
    refused(
        "pendulum",
        &["controller.joint.0.stick_window_periods=1"],
        &["stick_window_periods", "= 1", "2 to 32"],
    );
    refused(
        "pendulum",
        &["controller.joint.0.stick_window_periods=33"],
        &["stick_window_periods", "33"],
    );
    refused(
        "pendulum",
        &["controller.joint.0.stick_band_counts=-1"],
        &["stick_band_counts", "-1"],
    );
    refused(
        "pendulum",
        &["controller.tde_watch_fraction=0"],
        &["controller.tde_watch_fraction", "(0, 1]"],
    );
    refused(
        "pendulum",
        &["controller.tde_watch_fraction=1.5"],
        &["controller.tde_watch_fraction", "1.5"],
    );
    refused(
        "pendulum",
        &["controller.tde_watch_window_s=0.005"],
        &["controller.tde_watch_window_s", "0.005", "[0.01, 4.096]"],
    );
    let p = load("pendulum", &[]).unwrap();
    assert_eq!(p.controller.tde_watch.window, 200);
    assert_eq!(p.controller.tde_watch.fraction, 0.5);
    let g = &p.controller.joint[0];
    assert_eq!((g.stick_window, g.stick_band), (3, 0.0));
    let p = load("pendulum", &["controller.joint.0.stick_band_counts=1.5"]).unwrap();
    let res = p.drive.axis[0].encoder.resolution();
    assert!((p.controller.joint[0].stick_band / res - 1.5).abs() < 1e-12);
}

#[test]
fn an_arm_mbar_outside_the_tdc_bound_is_refused_at_load_and_online_in_the_same_words() {
    // The case: mbar = 100 on the 3-DOF arm (3000× the preset's).
    let set = "controller.joint.1.mbar=100";
    let at_load = refused(
        "faraman-at2",
        &[set],
        &[
            "<embedded faraman-at2>",
            "controller.joint[1].mbar",
            "= 100",
            "must satisfy the TDC stability bound",
            "‖I − M(θ)⁻¹·M̄‖ < 1",
        ],
    );
    let mut t = Tunable::new(Source::embedded("faraman-at2").unwrap(), Vec::new()).unwrap();
    let before = *t.preset();
    let online = t.set(set).unwrap_err().to_string();
    assert_eq!(online, at_load);
    assert_eq!(*t.preset(), before, "a refused set changes nothing");
    // The same words as the 1-DOF plants' refusal.
    let one_dof = refused("pendulum", &["controller.joint.0.mbar=2.5"], &[]);
    for words in [
        "must satisfy the TDC stability bound",
        "0 < mbar < 2·M =",
        "for this plant",
    ] {
        assert!(
            one_dof.contains(words) && at_load.contains(words),
            "{words}"
        );
    }
    // Just inside on every joint loads; TDCGS's mbar_stick is held to the same bound.
    assert!(load("faraman-at2", &[]).is_ok());
    refused(
        "faraman-at2",
        &["controller.joint.2.mbar_stick=1.0"],
        &["controller.joint[2].mbar_stick", "TDC stability bound"],
    );
    // A small M̄ is inside (|1 − M̄/M| < 1 on the diagonal); zero is not (norm 1).
    assert!(load("faraman-at2", &["controller.joint.0.mbar=0.005"]).is_ok());
}
