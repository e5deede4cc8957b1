//! Every shipped preset loads, and bad input is refused with a message that names the
//! key, the value and what is allowed.

use config::{ConfigError, Source};

fn load_err(name: &str, overrides: &[&str]) -> String {
    let source = Source::embedded(name).expect("embedded");
    let overrides: Vec<String> = overrides.iter().map(|s| (*s).to_owned()).collect();
    match config::load(&source, &overrides) {
        Ok(_) => panic!("{overrides:?} was accepted"),
        Err(e) => e.to_string(),
    }
}

fn assert_mentions(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "error {msg:?} does not mention {p:?}");
    }
}

#[test]
fn every_embedded_preset_loads() {
    for (name, _) in config::EMBEDDED {
        let source = Source::embedded(name).expect("embedded");
        config::load(&source, &[]).unwrap_or_else(|e| panic!("{name}: {e}"));
    }
}

#[test]
fn the_preset_files_load_from_disk_like_the_embedded_ones() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/presets");
    for (name, _) in config::EMBEDDED {
        let from_file = config::load(
            &Source::file(&dir.join(format!("{name}.toml"))).expect("read"),
            &[],
        )
        .expect("valid");
        assert_eq!(from_file.name(), name);
    }
}

#[test]
fn an_unknown_key_is_refused_by_name() {
    let msg = load_err("pendulum", &["controller.joint.0.k_gee=3.0"]);
    assert_mentions(
        &msg,
        &[
            "<embedded pendulum>",
            "controller.joint[0]",
            "unknown field `k_gee`",
            "k_ge_per_s",
        ],
    );
    let msg = load_err("jtm10", &["plant.frobnicate=1"]);
    assert_mentions(&msg, &["unknown field `frobnicate`"]);
}

#[test]
fn a_negative_gain_is_refused_with_the_allowed_range() {
    let msg = load_err("pendulum", &["controller.joint.0.k_ge_per_s=-5.0"]);
    assert_mentions(&msg, &["controller.joint[0].k_ge_per_s", "-5", "[0, 1000)"]);
    let msg = load_err(
        "jtm10",
        &["controller.joint.0.natural_frequency_rad_s=-1.0"],
    );
    assert_mentions(&msg, &["natural_frequency_rad_s", "-1", "(0,"]);
}

#[test]
fn nan_and_infinity_are_refused() {
    let msg = load_err("pendulum", &["controller.joint.0.mbar=nan"]);
    assert_mentions(&msg, &["controller.joint[0].mbar", "NaN"]);
    let msg = load_err("jtm10", &["plant.friction.0.coulomb=inf"]);
    assert_mentions(&msg, &["plant.friction[0].coulomb", "inf", "finite"]);
}

#[test]
fn mbar_outside_the_stability_bound_is_refused() {
    // Pendulum: M = m·l² = 1, so 0 < M̄ < 2.
    let msg = load_err("pendulum", &["controller.joint.0.mbar=2.5"]);
    assert_mentions(
        &msg,
        &["controller.joint[0].mbar", "2.5", "0 < mbar < 2·M = 2"],
    );
    let msg = load_err("pendulum", &["controller.joint.0.mbar=0.0"]);
    assert_mentions(&msg, &["controller.joint[0].mbar", "0 < mbar"]);
    // JTM10: M = M·R_i/K_T = 2.85 V per m/s².
    let msg = load_err("jtm10", &["controller.joint.0.mbar=6.0"]);
    assert_mentions(&msg, &["controller.joint[0].mbar", "6", "2.85"]);
    // Inside the bound is fine.
    let source = Source::embedded("pendulum").expect("embedded");
    assert!(config::load(&source, &["controller.joint.0.mbar=1.9".to_owned()]).is_ok());
}

#[test]
fn bad_choices_and_overrides_name_what_is_allowed() {
    assert_mentions(
        &load_err("pendulum", &["controller.law=\"pid\""]),
        &["controller.law", "\"pid\"", "\"tdcge\""],
    );
    assert_mentions(
        &load_err("pendulum", &["plant.substep_s=0.0003"]),
        &["plant.substep_s", "whole number"],
    );
    assert_mentions(
        &load_err("pendulum", &["runtime.priority=120"]),
        &["runtime.priority", "120", "99"],
    );
    assert_mentions(
        &load_err("pendulum", &["controller.joint.3.mbar=1.0"]),
        &["--set", "index 3 out of range"],
    );
    assert_mentions(
        &load_err("pendulum", &["no_equals_sign"]),
        &["--set no_equals_sign", "key=value"],
    );
    assert_mentions(
        &load_err("jtm10", &["plant.friction.0.stiction=1.0"]),
        &["plant.friction[0].stiction", "≥ coulomb"],
    );
}

#[test]
fn a_syntax_error_names_the_file() {
    let dir = std::env::temp_dir().join(format!("tdc-presets-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    let path = dir.join("broken.toml");
    std::fs::write(&path, "name = \"x\"\n[drive\n").expect("write");
    let err = config::load(&Source::file(&path).expect("read"), &[]).expect_err("broken");
    assert!(matches!(err, ConfigError::Syntax { .. }));
    assert!(err.to_string().contains("broken.toml"), "{err}");
    let missing = Source::file(&dir.join("absent.toml")).expect_err("absent");
    assert!(missing.to_string().contains("absent.toml"), "{missing}");
}

#[test]
fn an_endless_or_oversized_preset_file_is_refused_without_reading_it_whole() {
    // A device is refused before it is read at all.
    let err = Source::file(std::path::Path::new("/dev/zero")).expect_err("endless");
    assert!(matches!(err, ConfigError::Input(_)), "{err}");
    assert_mentions(
        &err.to_string(),
        &["/dev/zero", "a character device, not a regular file"],
    );
    let dir = std::env::temp_dir().join(format!("tdc-presets-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    let big = dir.join("big.toml");
    std::fs::write(&big, "# padding\n".repeat(200_000)).expect("write");
    let err = Source::file(&big).expect_err("2 MB");
    assert!(matches!(err, ConfigError::TooLarge { .. }), "{err}");
    let binary = dir.join("binary.toml");
    std::fs::write(&binary, [b'n', b'=', 0xff, 0xfe]).expect("write");
    let err = Source::file(&binary).expect_err("not UTF-8");
    assert_mentions(&err.to_string(), &["binary.toml", "not UTF-8"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_command_lines_are_refused_by_name() {
    use tdc_tests::bins;
    let run = |args: &[&str]| {
        let out = bins::controller().args(args).output().expect("controller");
        assert!(!out.status.success(), "{args:?} was accepted");
        bins::plain(&String::from_utf8_lossy(&out.stderr))
    };
    assert_mentions(
        &run(&["--startup-timeout-s", "1e20"]),
        &["--startup-timeout-s 100000000000000000000", "(0, 3600]"],
    );
    assert_mentions(
        &run(&["--startup-timeout-s", "-1"]),
        &["--startup-timeout-s -1"],
    );
    assert_mentions(
        &run(&[
            "--config",
            "config/presets/jtm10.toml",
            "--preset",
            "pendulum",
        ]),
        &["--config", "cannot be used with", "--preset"],
    );
    let out = bins::plant_sim()
        .args(["--watchdog-ms", "-5"])
        .output()
        .expect("plant-sim");
    assert!(!out.status.success());
    assert_mentions(
        &String::from_utf8_lossy(&out.stderr),
        &["--watchdog-ms -5", "0 to 60000"],
    );
}

#[test]
fn a_bad_fault_schedule_is_refused_naming_the_entry_and_key() {
    let f = |entry: &str| format!("plant.fault=[{entry}]");
    let cases: [(&str, &[&str]); 7] = [
        (
            r#"{kind="teleport", at_s=1}"#,
            &["plant.fault[0].kind", "\"teleport\"", "encoder_jump"],
        ),
        (
            r#"{kind="encoder_frozen", at_s=1}"#,
            &["plant.fault[0].duration_s", "missing", "needs it"],
        ),
        (
            r#"{kind="kill", at_s=1, counts=3}"#,
            &["plant.fault[0].counts", "not a key of a kill fault"],
        ),
        (
            r#"{kind="kill", at_s=1, at_cycle=1000}"#,
            &["plant.fault[0].at_s", "exactly one of at_s and at_cycle"],
        ),
        (
            r#"{kind="encoder_jump", at_s=1, counts=2.5}"#,
            &["plant.fault[0].counts", "2.5", "whole number"],
        ),
        (
            r#"{kind="device_error", axis=3, at_s=1}"#,
            &["plant.fault[0].axis", "3", "0 to 0"],
        ),
        (
            r#"{kind="feedback_delayed", at_s=-1, duration_s=1, delay_ms=2}"#,
            &["plant.fault[0].at_s", "-1"],
        ),
    ];
    for (entry, parts) in cases {
        assert_mentions(&load_err("pendulum", &[&f(entry)]), parts);
    }
    let nine = [r#"{kind="kill", at_s=1}"#; 9].join(",");
    assert_mentions(
        &load_err("pendulum", &[&f(&nine)]),
        &["plant.fault", "9 entries", "at most 8"],
    );
    // A good one loads, on the drive's clock.
    let p = tdc_tests::preset(
        "pendulum",
        &[&f(
            r#"{kind="noise_burst", at_cycle=1500, duration_s=0.5, counts=3}"#,
        )],
    );
    let fault = p.plant.faults.iter().next().expect("one fault");
    assert_eq!(
        (fault.at_ns, fault.duration_ns),
        (1_500_000_000, 500_000_000)
    );
    assert_eq!(fault.kind, config::FaultKind::NoiseBurst { counts: 3.0 });
}

#[test]
fn a_transport_fault_is_refused_by_the_in_process_backend() {
    let out = tdc_tests::bins::controller()
        .args(["--set", r#"plant.fault=[{kind="kill", at_s=1}]"#])
        .output()
        .expect("controller");
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("plant.fault[0].kind = kill: a transport fault needs a drive process"),
        "{err}"
    );
}

#[test]
fn a_long_run_logs_its_progress_without_colour_into_a_pipe() {
    let out = tdc_tests::bins::controller()
        .args([
            "--preset",
            "faraman-at2",
            "--duration-s",
            "1000",
            "--progress-s",
            "0.3",
        ])
        .output()
        .expect("controller");
    assert!(out.status.success());
    let log = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("progress: t = "))
        .collect();
    assert!(!lines.is_empty(), "no progress line in\n{log}");
    assert!(
        lines[0].contains("of 1000.0") && lines[0].contains("cycles/s") && lines[0].contains("ETA"),
        "{}",
        lines[0]
    );
    assert!(!log.contains('\u{1b}'), "colour codes in a pipe:\n{log}");
}

#[test]
fn the_version_names_its_commit_and_an_embedded_preset_prints_as_it_loads() {
    let out = tdc_tests::bins::controller()
        .arg("--version")
        .output()
        .expect("controller");
    let version = String::from_utf8_lossy(&out.stdout);
    let commit = version
        .split("(commit ")
        .nth(1)
        .and_then(|c| c.split(')').next())
        .unwrap_or_else(|| panic!("no commit in {version:?}"));
    assert!(
        commit == "unknown"
            || (commit.len() == 12 && commit.chars().all(|c| c.is_ascii_hexdigit())),
        "{version}"
    );
    let out = tdc_tests::bins::controller()
        .args(["--print-preset", "jtm10"])
        .output()
        .expect("controller");
    assert!(out.status.success());
    let printed = config::Source {
        label: "printed".into(),
        text: String::from_utf8(out.stdout).expect("UTF-8"),
    };
    let embedded = config::Source::embedded("jtm10").expect("jtm10");
    assert_eq!(
        config::load(&printed, &[]).expect("loads"),
        config::load(&embedded, &[]).expect("loads")
    );
    let bad = tdc_tests::bins::controller()
        .args(["--print-preset", "nope"])
        .output()
        .expect("controller");
    assert!(!bad.status.success());
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("pendulum"),
        "names the choices"
    );
}

#[test]
fn an_axis_name_that_would_break_a_recording_column_is_refused() {
    for bad in ["a,b", "1st", "sp ace", "\"q\""] {
        let e = config::load(
            &Source::embedded("pendulum").expect("pendulum"),
            &[config::string_override("drive.axis.0.name", bad)],
        )
        .expect_err(bad)
        .to_string();
        assert!(
            e.contains("drive.axis[0].name") && e.contains("[A-Za-z0-9_-]"),
            "{bad}: {e}"
        );
    }
    config::load(
        &Source::embedded("pendulum").expect("pendulum"),
        &[config::string_override("drive.axis.0.name", "arm_1-left")],
    )
    .expect("a well-formed name");
}

#[test]
fn the_deployment_guide_shows_the_unit_files_of_deploy_as_they_are() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let guide = std::fs::read_to_string(root.join("docs/deployment.md")).expect("guide");
    for name in [
        "tdc.service",
        "tdc-drive.service",
        "tdc-controller.service",
        "tdc.conf",
    ] {
        let file = std::fs::read_to_string(root.join("deploy").join(name)).expect(name);
        let marker = format!("[`deploy/{name}`](../deploy/{name})):");
        let at = guide
            .find(&marker)
            .unwrap_or_else(|| panic!("the guide cites {name}"));
        let after = &guide[at..];
        let start = after.find("```").expect("a block");
        let body = &after[start..];
        let body = &body[body.find('\n').expect("fence line") + 1..];
        let body = &body[..body.find("```").expect("the block's end")];
        assert_eq!(
            body, file,
            "docs/deployment.md's {name} differs from deploy/{name}"
        );
    }
}

#[test]
fn the_deploy_units_pass_systemd_analyze_verify_and_a_misspelt_key_would_not() {
    // `systemd-analyze verify` parses each unit as systemd would: unknown keys, bad
    // values, missing dependencies and executables are reported. The units name the
    // binaries where `cargo install --root /usr/local` puts them; here they point at
    // this build's.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = std::env::temp_dir().join(format!("tdc-units-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let bin = tdc_tests::bins::bin("controller")
        .parent()
        .expect("bin dir")
        .display()
        .to_string();
    let verify = |dir: &std::path::Path| {
        let mut units: Vec<String> = std::fs::read_dir(dir)
            .expect("dir")
            .map(|e| e.expect("entry").path().display().to_string())
            .collect();
        units.sort();
        let out = std::process::Command::new("systemd-analyze")
            .arg("verify")
            .args(&units)
            .current_dir(dir)
            .output()
            .expect("systemd-analyze (Debian's systemd package; .ci/run installs it)");
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stderr).into_owned()
                + &String::from_utf8_lossy(&out.stdout),
        )
    };
    for name in ["tdc.service", "tdc-drive.service", "tdc-controller.service"] {
        let text = std::fs::read_to_string(root.join("deploy").join(name)).expect(name);
        assert!(text.contains("ExecStart=/usr/local/bin/"), "{name}");
        std::fs::write(dir.join(name), text.replace("/usr/local/bin", &bin)).expect("copy");
    }
    let (ok, said) = verify(&dir);
    assert!(ok && said.trim().is_empty(), "deploy/: {said}");
    // The same check finds a misspelt limit.
    let unit = dir.join("tdc.service");
    let text = std::fs::read_to_string(&unit).expect("unit");
    std::fs::write(&unit, text.replace("LimitRTPRIO=80", "LimitRTPRIOO=80")).expect("write");
    let (_, said) = verify(&dir);
    assert!(said.contains("LimitRTPRIOO"), "{said}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_ethercat_section_loads_and_a_bad_one_is_refused_naming_the_key() {
    let bus =
        |axis: &str, rest: &str| format!("ethercat={{interface=\"ecm0\", {rest}axis=[{axis}]}}");
    let good = "{bus_position=0, vendor_id=0x29c, product_code=0x03b11002, \
                increments_per_revolution=8192, gear_ratio=120.0}";
    let p = tdc_tests::preset("pendulum", &[&bus(good, "")]);
    let e = p.ethercat.expect("the section");
    assert_eq!(e.interface(), "ecm0");
    assert_eq!(e.pdu_timeout_ns, 2_000_000, "two periods by default");
    assert_eq!(
        (e.max_lost_frames, e.distributed_clocks, e.sync0_shift_ns),
        (2, false, 0)
    );
    assert_eq!(
        (
            e.axis[0].vendor_id,
            e.axis[0].product_code,
            e.axis[0].rated_torque_n_m
        ),
        (0x29c, 0x03b1_1002, None)
    );
    assert!(tdc_tests::preset("pendulum", &[]).ethercat.is_none());
    assert_eq!(e.sm_watchdog_100us, None, "the SubDevice's own by default");
    let p = tdc_tests::preset("pendulum", &[&bus(good, "sm_watchdog_ms=100, ")]);
    assert_eq!(
        p.ethercat.expect("the section").sm_watchdog_100us,
        Some(1000)
    );
    // Distributed clocks: SYNC0 half a period after each deadline unless told.
    let p = tdc_tests::preset("pendulum", &[&bus(good, "distributed_clocks=true, ")]);
    let e = p.ethercat.expect("the section");
    assert_eq!(
        (e.distributed_clocks, e.sync0_shift_ns, e.period_ns),
        (true, 500_000, 1_000_000)
    );
    let p = tdc_tests::preset(
        "pendulum",
        &[&bus(good, "distributed_clocks=true, sync0_shift_ms=0.2, ")],
    );
    assert_eq!(p.ethercat.expect("the section").sync0_shift_ns, 200_000);
    assert_eq!(e.dc_sync_every, 1, "every frame by default");
    let cases: [(String, &[&str]); 14] = [
        (
            bus(good, "dc_sync_every=10, "),
            &[
                "ethercat.dc_sync_every",
                "10",
                "set ethercat.distributed_clocks = true",
            ],
        ),
        (
            bus(good, "distributed_clocks=true, dc_sync_every=0, "),
            &["ethercat.dc_sync_every", "0", "must be 1 to 1000"],
        ),
        (
            bus(good, "sm_watchdog_ms=10, "),
            &["ethercat.sm_watchdog_ms", "10", "[20, 6000)"],
        ),
        (
            bus(good, "sync0_shift_ms=0.2, "),
            &[
                "ethercat.sync0_shift_ms",
                "0.2",
                "set ethercat.distributed_clocks = true",
            ],
        ),
        (
            bus(good, "distributed_clocks=true, sync0_shift_ms=1.0, "),
            &["ethercat.sync0_shift_ms", "1", "(0, 1)"],
        ),
        (
            bus(good, "distributed_clocks=true, sync0_shift_ms=0, "),
            &["ethercat.sync0_shift_ms", "0", "(0, 1)"],
        ),
        (
            bus(good, "distributed_clocks=true, sync0_shift_ms=0.9999996, "),
            &[
                "ethercat.sync0_shift_ms",
                "0.9999996",
                "below the period, 1 ms, in whole ns",
            ],
        ),
        (
            "ethercat={interface=\"eth 1\", axis=[]}".into(),
            &["ethercat.interface", "\"eth 1\"", "[A-Za-z0-9_.:-]"],
        ),
        (
            bus(&good.replace("8192", "4096"), ""),
            &[
                "ethercat.axis[0].increments_per_revolution",
                "4096",
                "encoder_lines 2048 = 8192",
            ],
        ),
        (
            bus(&good.replace("120.0", "100.0"), ""),
            &[
                "ethercat.axis[0].gear_ratio",
                "100",
                "drive.axis[0].gear_ratio, 120",
            ],
        ),
        (
            bus(&good.replace("}", ", rated_torque_n_m=-1}"), ""),
            &["ethercat.axis[0].rated_torque_n_m", "-1"],
        ),
        (
            bus(&format!("{good}, {good}"), ""),
            &[
                "ethercat.axis",
                "2 tables",
                "one [[ethercat.axis]] per [[drive.axis]] (1)",
            ],
        ),
        (
            bus(good, "max_lost_frames=1000, "),
            &["ethercat.max_lost_frames", "1000", "at most 100"],
        ),
        (
            bus(good, "pdu_timeout_ms=0, "),
            &["ethercat.pdu_timeout_ms", "0"],
        ),
    ];
    for (set, parts) in &cases {
        assert_mentions(&load_err("pendulum", &[set]), parts);
    }
    // The position actual value is an i32: the counter must be 32 bits wide.
    assert_mentions(
        &load_err(
            "pendulum",
            &["drive.axis.0.counter_bits=16", &bus(good, "")],
        ),
        &["drive.axis[0].counter_bits", "16", "must be 32"],
    );
    // CST only: a voltage-mode preset cannot have an EtherCAT bus.
    let jtm = "{bus_position=0, vendor_id=1, product_code=2, increments_per_revolution=8, gear_ratio=1.0}";
    assert_mentions(
        &load_err("jtm10", &[&bus(jtm, "")]),
        &["drive.mode", "\"voltage\"", "cyclic synchronous torque"],
    );
}
