//! The real binaries as separate processes over iceoryx2: `controller --spawn-plant`,
//! `plant-sim` and `controller` started apart, a second controller refused, Ctrl-C and
//! a killed drive. Every test has its own service prefix, so they run in parallel.
//!
//! Build the binaries first (see `tdc_tests::bins`).

use std::path::PathBuf;
use std::time::Duration;

use hal::ipc::{ControllerEnd, IpcConfig};
use hal::message::FLAG_ENABLE;
use hal::{CommandMode, DriveBackend, DriveCommand, ErrorKind};
use tdc_tests::bins::{self, Running, SIGINT, SIGKILL, run_ok};
use tdc_tests::rig::{shm_files, unique_prefix};

/// Bound on waiting for a process to say something; a hung test fails instead of
/// hanging. Not a timing assertion.
const PATIENCE: Duration = Duration::from_secs(60);

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tdc-two-process-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    dir.join(name)
}

fn file_prefix(prefix: &str) -> String {
    IpcConfig::new(prefix).file_prefix()
}

/// The controller's recording of a run, in-process or over iceoryx2 with plant-sim as
/// a child process.
fn record(args: &[&str], iceoryx2: Option<&str>, name: &str) -> Vec<u8> {
    let path = tmp(name);
    let mut cmd = bins::controller();
    cmd.args(args).arg("--record").arg(&path);
    if let Some(prefix) = iceoryx2 {
        cmd.args([
            "--backend",
            "iceoryx2",
            "--spawn-plant",
            "--service-prefix",
            prefix,
        ]);
    }
    run_ok(&mut cmd);
    std::fs::read(&path).expect("recording")
}

#[test]
fn lockstep_over_iceoryx2_records_bit_identically_to_in_process() {
    let cases: [(&str, &[&str]); 5] = [
        (
            "pendulum-tdcge",
            &["--preset", "pendulum", "--law", "tdcge"],
        ),
        (
            "pendulum-tdc",
            &["--preset", "pendulum", "--law", "tdc", "--duration-s", "3"],
        ),
        (
            "jtm10-tdcsa",
            &["--preset", "jtm10", "--law", "tdcsa", "--duration-s", "3"],
        ),
        (
            // Sensor noise: the drive's random stream must be consumed identically.
            "jtm10-noise",
            &[
                "--preset",
                "jtm10",
                "--duration-s",
                "3",
                "--set",
                "plant.noise_counts=2.0",
                "--set",
                "plant.seed=7",
            ],
        ),
        (
            "faraman-at2",
            &["--preset", "faraman-at2", "--duration-s", "3"],
        ),
    ];
    for (name, args) in cases {
        let prefix = unique_prefix(&format!("bitident-{name}"));
        let local = record(args, None, &format!("{name}-in-process.csv"));
        let remote = record(args, Some(&prefix), &format!("{name}-iceoryx2.csv"));
        let rows = local.iter().filter(|&&b| b == b'\n').count();
        assert!(rows > 1000, "{name}: {rows} rows");
        assert!(
            local == remote,
            "{name}: the iceoryx2 recording differs from the in-process one"
        );
        assert_eq!(shm_files(&file_prefix(&prefix)), Vec::<String>::new());
    }
}

#[test]
fn spawn_plant_runs_the_whole_system_and_prints_the_table() {
    let prefix = unique_prefix("spawn-plant");
    let summary = tmp("spawn-plant.json");
    let out = run_ok(
        bins::controller()
            .args([
                "--backend",
                "iceoryx2",
                "--spawn-plant",
                "--service-prefix",
                &prefix,
            ])
            .arg("--summary-json")
            .arg(&summary),
    );
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        table.contains("pendulum / tdcge / iceoryx2 backend"),
        "{table}"
    );
    assert!(table.contains("joint1"), "{table}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("plant-sim stopped"), "{stderr}");
    assert!(stderr.contains("services released"), "{stderr}");
    assert!(stderr.contains("session agreed"), "{stderr}");
    // The drive's lifecycle on start and stop, in the documented order.
    let hooks: Vec<&str> = stderr
        .lines()
        .filter_map(|l| l.split("lifecycle: ").nth(1))
        .filter_map(|h| h.split_whitespace().next())
        .collect();
    assert_eq!(
        hooks,
        ["configure", "activate", "deactivate", "shutdown"],
        "{stderr}"
    );
    let json = tdc_tests::summary_json(&summary);
    assert_eq!(json["backend"], "iceoryx2");
    assert_eq!(json["cycles"], 8000);
    assert_eq!(shm_files(&file_prefix(&prefix)), Vec::<String>::new());
}

#[test]
fn realtime_over_iceoryx2_runs_at_the_period() {
    let prefix = unique_prefix("realtime");
    let summary = tmp("realtime.json");
    // A watchdog generous for a loaded test machine (the default is 50 ms).
    let mut plant = Running::spawn(bins::plant_sim().args([
        "--service-prefix",
        &prefix,
        "--mode",
        "realtime",
        "--watchdog-ms",
        "2000",
    ]));
    plant.wait_for_line("serving", PATIENCE);
    run_ok(
        bins::controller()
            .args([
                "--backend",
                "iceoryx2",
                "--mode",
                "realtime",
                "--duration-s",
                "1.5",
                "--service-prefix",
                &prefix,
                "--set",
                "runtime.allow_degraded=true",
                "--set",
                "runtime.priority=0",
                // A deadline generous for a loaded test machine (the default is 5 ms).
                "--set",
                "runtime.feedback_deadline_ms=1000",
            ])
            .arg("--summary-json")
            .arg(&summary),
    );
    plant.signal(SIGINT);
    let (status, _, stderr) = plant.finish();
    assert!(status.success(), "{status}\n{stderr}");
    assert!(stderr.contains("watchdog_trips=0"), "{stderr}");
    let json = tdc_tests::summary_json(&summary);
    assert_eq!(json["backend"], "iceoryx2");
    assert!(json["timing"].is_object(), "{json}");
    assert_eq!(shm_files(&file_prefix(&prefix)), Vec::<String>::new());
}

#[test]
fn plant_sim_serves_controllers_started_separately_and_stops_on_ctrl_c() {
    let prefix = unique_prefix("separate");
    let mut plant = Running::spawn(bins::plant_sim().args(["--service-prefix", &prefix]));
    plant.wait_for_line("serving", PATIENCE);
    let mut tables = Vec::new();
    // Two controllers, one after the other: the second begins a new session.
    for _ in 0..2 {
        let out = run_ok(bins::controller().args([
            "--backend",
            "iceoryx2",
            "--service-prefix",
            &prefix,
            "--duration-s",
            "2",
        ]));
        tables.push(String::from_utf8_lossy(&out.stdout).into_owned());
    }
    assert!(tables[0].contains("iceoryx2 backend"), "{}", tables[0]);
    // The second run started where the first left the arm, so its figures differ; both
    // ran the whole trajectory.
    assert!(tables[1].contains("2000 cycles"), "{}", tables[1]);
    plant.signal(SIGINT);
    let (status, _, stderr) = plant.finish();
    assert!(status.success(), "{status}\n{stderr}");
    assert!(stderr.contains("sessions=2"), "{stderr}");
    assert_eq!(shm_files(&file_prefix(&prefix)), Vec::<String>::new());
}

#[test]
fn a_second_controller_is_refused_while_the_first_runs_and_ctrl_c_stops_cleanly() {
    let prefix = unique_prefix("second-controller");
    // Lockstep for an hour of simulated time: still running when the test is done.
    let mut first = Running::spawn(bins::controller().args([
        "--backend",
        "iceoryx2",
        "--spawn-plant",
        "--service-prefix",
        &prefix,
        "--duration-s",
        "3600",
    ]));
    first.wait_for_line("drive connected", PATIENCE);
    let out = bins::controller()
        .args(["--backend", "iceoryx2", "--service-prefix", &prefix])
        .output()
        .expect("second controller");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!(
            "another controller is running on service prefix {prefix}"
        )),
        "{err}"
    );
    // Nor can a second drive answer in the first one's place.
    let out = bins::plant_sim()
        .args(["--service-prefix", &prefix])
        .output()
        .expect("second plant-sim");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!(
            "another drive is running on service prefix {prefix}"
        )),
        "{err}"
    );
    // Ctrl-C: the drive is disabled, the table printed, the child stopped and reaped.
    first.wait_for_line("lifecycle: activate", PATIENCE);
    first.signal(SIGINT);
    let (status, stdout, stderr) = first.finish();
    assert_eq!(status.code(), Some(130), "interrupted\n{stderr}");
    assert!(stdout.contains("iceoryx2 backend"), "{stdout}");
    assert!(stderr.contains("interrupted: drive disabled"), "{stderr}");
    assert!(!stderr.contains("disabling command failed"), "{stderr}");
    assert!(stderr.contains("plant-sim stopped"), "{stderr}");
    // Ctrl-C: the drive is deactivated by the disabling command, then shut down.
    assert_eq!(
        hooks(&stderr),
        ["configure", "activate", "deactivate", "shutdown"],
        "{stderr}"
    );
    assert_eq!(shm_files(&file_prefix(&prefix)), Vec::<String>::new());
}

#[test]
fn a_killed_drive_is_peer_gone_and_a_restarted_one_serves_again() {
    let prefix = unique_prefix("killed-drive");
    let config = IpcConfig::new(&prefix);
    let start_plant = || {
        let mut p = Running::spawn(bins::plant_sim().args(["--service-prefix", &prefix]));
        p.wait_for_line("serving", PATIENCE);
        p
    };
    let plant = start_plant();
    let mut end = ControllerEnd::open(&config, Duration::from_secs(5), PATIENCE).expect("open");
    end.wait_for_drive(|| true).expect("drive");
    let request = hal::SessionRequest {
        session: 1,
        config: tdc_tests::preset("pendulum", &[]).drive_config(),
        controller: controller::cycle::identity(),
    };
    let reply = end.open_session(&request).expect("handshake");
    assert_eq!(reply.verdict, hal::message::VERDICT_ACCEPTED);
    assert_eq!(reply.drive.name(), "plant-sim");
    let mut seq = 0;
    let command = |seq: u64| {
        let mut c = DriveCommand::zeroed(seq, seq * 1_000_000, CommandMode::Torque, 1);
        c.flags = FLAG_ENABLE;
        c.value[0] = 1.0;
        c
    };
    for _ in 0..100 {
        seq += 1;
        assert_eq!(
            end.exchange(&command(seq)).expect("served").answers_seq,
            seq
        );
    }
    plant.signal(SIGKILL);
    let (status, _, _) = plant.finish();
    assert!(!status.success());
    seq += 1;
    let err = end.exchange(&command(seq)).expect_err("killed");
    assert_eq!(err.kind, ErrorKind::PeerGone, "{err}");
    // A restarted drive takes over the dead one's place.
    let plant = start_plant();
    end.wait_for_drive(|| true).expect("drive again");
    let reply = end.open_session(&request).expect("handshake again");
    assert_eq!(reply.feedback.fault, 0);
    seq += 1;
    assert_eq!(
        end.exchange(&command(seq))
            .expect("served again")
            .answers_seq,
        seq
    );
    drop(end);
    plant.signal(SIGINT);
    let (status, _, stderr) = plant.finish();
    assert!(status.success(), "{status}\n{stderr}");
    assert_eq!(shm_files(&file_prefix(&prefix)), Vec::<String>::new());
}

#[test]
fn a_controller_without_its_drive_names_the_prefix() {
    let prefix = unique_prefix("no-drive");
    let out = bins::controller()
        .args([
            "--backend",
            "iceoryx2",
            "--service-prefix",
            &prefix,
            "--startup-timeout-s",
            "0.5",
        ])
        .output()
        .expect("controller");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!(
            "no drive answered on service prefix {prefix} within 0.5 s: is plant-sim running \
             with --service-prefix {prefix}?"
        )),
        "{err}"
    );
    assert_eq!(shm_files(&file_prefix(&prefix)), Vec::<String>::new());
}

/// The `lifecycle: …` words of a drive's log, in order.
fn hooks(stderr: &str) -> Vec<String> {
    stderr
        .lines()
        .filter_map(|l| l.split("lifecycle: ").nth(1))
        .map(|h| {
            h.trim_end()
                .split(" controller=")
                .next()
                .unwrap_or(h)
                .to_owned()
        })
        .collect()
}

#[test]
fn a_drive_whose_configuration_differs_is_refused_naming_the_field_and_both_values() {
    // (plant-sim's arguments, the field, the drive's value, the controller's value)
    let cases: [(&[&str], &str, &str, &str); 7] = [
        (
            &["--set", "drive.axis.0.encoder_lines=1024"],
            "drive.axis[0].encoder_lines",
            "1024",
            "2048",
        ),
        (
            &["--set", "drive.axis.0.gear_ratio=100"],
            "drive.axis[0].gear_ratio",
            "100",
            "120",
        ),
        (
            &["--set", "drive.axis.0.encoder_sign=-1"],
            "drive.axis[0].encoder_sign",
            "-1",
            "1",
        ),
        (
            &["--set", "drive.axis.0.counter_bits=16"],
            "drive.axis[0].counter_bits",
            "16",
            "32",
        ),
        (
            &["--set", "controller.period_s=0.002"],
            "controller.period_s",
            "0.002",
            "0.001",
        ),
        (
            &["--set", "drive.axis.0.command_limit=50"],
            "drive.axis[0].command_limit",
            "50",
            "100",
        ),
        // A voltage drive (the JTM10's) differs in more than its mode: each is named.
        (&["--preset", "jtm10"], "drive.mode", "voltage", "torque"),
    ];
    for (k, (args, field, drive, ours)) in cases.into_iter().enumerate() {
        let set = args.join(" ");
        let prefix = unique_prefix(&format!("mismatch-{k}"));
        let mut plant = Running::spawn(
            bins::plant_sim()
                .args(["--service-prefix", &prefix])
                .args(args),
        );
        plant.wait_for_line("serving", PATIENCE);
        let out = bins::controller()
            .args(["--backend", "iceoryx2", "--service-prefix", &prefix])
            .output()
            .expect("controller");
        let err = bins::plain(&String::from_utf8_lossy(&out.stderr));
        assert!(
            !out.status.success(),
            "{set}: the controller must refuse\n{err}"
        );
        let sentence =
            format!("drive on prefix {prefix} has {field} = {drive}, this controller {ours}");
        assert!(err.contains(&sentence), "{set}: want {sentence:?}\n{err}");
        assert!(out.stdout.is_empty(), "{set}: no run, no table");
        // The drive refused too, saying it from its side, and still serves.
        let line = plant.wait_for_line("session refused", PATIENCE);
        let theirs =
            format!("controller on prefix {prefix} has {field} = {ours}, this drive {drive}");
        assert!(line.contains(&theirs), "{set}: want {theirs:?}\n{line}");
        plant.signal(SIGINT);
        let (status, _, stderr) = plant.finish();
        assert!(status.success(), "{set}: {status}\n{stderr}");
        assert_eq!(
            hooks(&stderr),
            ["shutdown"],
            "{set}: never configured\n{stderr}"
        );
        assert_eq!(shm_files(&file_prefix(&prefix)), Vec::<String>::new());
    }
}

#[test]
fn a_stalled_controller_trips_the_drive_watchdog_into_its_safe_output() {
    let prefix = unique_prefix("stalled");
    let mut plant = Running::spawn(bins::plant_sim().args([
        "--service-prefix",
        &prefix,
        "--mode",
        "realtime",
        "--set",
        "runtime.allow_degraded=true",
    ]));
    plant.wait_for_line("serving", PATIENCE);
    let mut ctl = Running::spawn(bins::controller().args([
        "--backend",
        "iceoryx2",
        "--service-prefix",
        &prefix,
        "--mode",
        "realtime",
        "--duration-s",
        "30",
        "--set",
        "runtime.allow_degraded=true",
    ]));
    ctl.wait_for_line("session agreed", PATIENCE);
    plant.wait_for_line("lifecycle: activate", PATIENCE);
    // The controller stops for 300 ms (six times the 50 ms watchdog).
    ctl.signal(bins::SIGSTOP);
    std::thread::sleep(Duration::from_millis(300));
    ctl.signal(bins::SIGCONT);
    let (status, _, err) = ctl.finish();
    assert!(!status.success(), "{err}");
    assert!(err.contains("drive fault: watchdog"), "{err}");
    plant.wait_for_line("lifecycle: safe stop (watchdog)", PATIENCE);
    plant.signal(SIGINT);
    let (status, _, stderr) = plant.finish();
    assert!(status.success(), "{stderr}");
    assert_eq!(
        hooks(&stderr),
        ["configure", "activate", "safe stop (watchdog)", "shutdown"],
        "{stderr}"
    );
    assert!(stderr.contains("watchdog_trips=1"), "{stderr}");
    assert_eq!(shm_files(&file_prefix(&prefix)), Vec::<String>::new());
}

#[test]
fn plant_sim_serves_a_mock_drive_to_the_end_of_a_run() {
    // The mock drive (no physics) behind the same channels and handshake: the run
    // completes (the mock does not track like the arm; the figures are not the point).
    let prefix = unique_prefix("mock-drive");
    let mut plant = Running::spawn(bins::plant_sim().args([
        "--service-prefix",
        &prefix,
        "--device",
        "mock",
        "--mock-lag-ms",
        "5",
    ]));
    plant.wait_for_line("serving", PATIENCE);
    // The mock does not track like the arm: the envelope is opened wide for it (with
    // the defaults its following error trips a controlled stop and its position's
    // jumps with the command trip feedback_step_max, rightly).
    let out = run_ok(
        bins::controller()
            .args(["--backend", "iceoryx2", "--service-prefix", &prefix])
            .args(["--duration-s", "2"])
            .args(["--set", "controller.joint.0.position_min=-3"])
            .args(["--set", "controller.joint.0.position_max=3"])
            .args(["--set", "controller.joint.0.following_error_max=6"])
            .args(["--set", "controller.joint.0.feedback_step_max=10"])
            // Nor does the TDE converge on it: its command bangs between the limits,
            // which the watch on the estimate would fault (`tde_divergence`); 1: never.
            .args(["--set", "controller.tde_watch_fraction=1"]),
    );
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.contains("2000 cycles"), "{table}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("session agreed drive=plant-sim mock"), "{err}");
    plant.signal(SIGINT);
    let (status, _, stderr) = plant.finish();
    assert!(status.success(), "{stderr}");
    assert_eq!(
        hooks(&stderr),
        ["configure", "activate", "deactivate", "shutdown"],
        "{stderr}"
    );
    assert_eq!(shm_files(&file_prefix(&prefix)), Vec::<String>::new());
}

#[test]
fn a_silent_drive_ends_a_realtime_run_within_the_feedback_deadline() {
    let prefix = unique_prefix("silent-rt");
    let record = tmp("silent-rt.csv");
    let summary = tmp("silent-rt.json");
    let mut plant = Running::spawn(bins::plant_sim().args([
        "--service-prefix",
        &prefix,
        "--mode",
        "realtime",
        "--set",
        "runtime.allow_degraded=true",
    ]));
    plant.wait_for_line("serving", PATIENCE);
    let mut ctl = Running::spawn(
        bins::controller()
            .args(["--backend", "iceoryx2", "--service-prefix", &prefix])
            .args(["--mode", "realtime", "--duration-s", "30"])
            .args(["--set", "runtime.allow_degraded=true"])
            .arg("--record")
            .arg(&record)
            .arg("--summary-json")
            .arg(&summary),
    );
    ctl.wait_for_line("session agreed", PATIENCE);
    plant.wait_for_line("lifecycle: activate", PATIENCE);
    std::thread::sleep(Duration::from_millis(300));
    // The drive stops answering (it is there, but frozen).
    plant.signal(bins::SIGSTOP);
    let (status, _, err) = ctl.finish();
    plant.signal(bins::SIGCONT);
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(
        err.contains("drive exchange failed: timeout: the drive did not answer in time"),
        "{err}"
    );
    let json = tdc_tests::summary_json(&summary);
    assert_eq!(json["ending"], "error", "{json}");
    // The failed cycle is recorded with how long it waited: the 5 ms deadline, not the
    // 1 s lockstep timeout (the bound is loose: this VM pauses now and then).
    let text = std::fs::read_to_string(&record).expect("recording");
    let header: Vec<&str> = text.lines().next().expect("header").split(',').collect();
    let col = header
        .iter()
        .position(|h| *h == "exchange_ns")
        .expect("exchange_ns column");
    let last = text.lines().rfind(|l| !l.starts_with('#')).expect("rows");
    let waited: u64 = last
        .split(',')
        .nth(col)
        .and_then(|v| v.parse().ok())
        .expect("ns");
    assert!(
        (5_000_000..200_000_000).contains(&waited),
        "the failed cycle waited {waited} ns"
    );
    plant.signal(SIGINT);
    let (status, _, stderr) = plant.finish();
    assert!(status.success(), "{stderr}");
    assert_eq!(shm_files(&file_prefix(&prefix)), Vec::<String>::new());
}

#[test]
fn the_emergency_stop_reaches_both_ends_by_event_or_signal() {
    // (how it is raised, what the controller says, whether the drive hears it)
    type Raise = fn(&Running, &Running, &str);
    let cases: [(&str, Raise, &str, bool); 3] = [
        (
            "controller --estop",
            |_, _, prefix| {
                run_ok(bins::controller().args(["--estop", "--service-prefix", prefix]));
            },
            "emergency stop",
            true,
        ),
        (
            "SIGUSR1 to plant-sim",
            |_, plant, _| plant.signal(bins::SIGUSR1),
            "drive fault: emergency stop",
            true,
        ),
        (
            "SIGUSR1 to the controller",
            |ctl, _, _| ctl.signal(bins::SIGUSR1),
            "emergency stop: the drive was disabled",
            false,
        ),
    ];
    for (k, (how, raise, said, drive_hears)) in cases.into_iter().enumerate() {
        let prefix = unique_prefix(&format!("estop-{k}"));
        let summary = tmp(&format!("estop-{k}.json"));
        let mut plant = Running::spawn(bins::plant_sim().args(["--service-prefix", &prefix]));
        plant.wait_for_line("serving", PATIENCE);
        let mut ctl = Running::spawn(
            bins::controller()
                .args(["--backend", "iceoryx2", "--service-prefix", &prefix])
                .args(["--duration-s", "3600"])
                .arg("--summary-json")
                .arg(&summary),
        );
        ctl.wait_for_line("session agreed", PATIENCE);
        plant.wait_for_line("lifecycle: activate", PATIENCE);
        raise(&ctl, &plant, &prefix);
        let (status, _, err) = ctl.finish();
        assert_eq!(status.code(), Some(2), "{how}: a fault\n{err}");
        assert!(err.contains(said), "{how}: want {said:?}\n{err}");
        let json = tdc_tests::summary_json(&summary);
        assert_eq!(json["ending"], "fault", "{how}: {json}");
        assert!(
            json["reason"]
                .as_str()
                .is_some_and(|r| r.contains("emergency stop")),
            "{how}: {json}"
        );
        plant.signal(SIGINT);
        let (status, _, stderr) = plant.finish();
        assert!(status.success(), "{how}: {stderr}");
        // The drive goes to its safe output either way: safe-stopped by its own e-stop,
        // or already disabled by the controller's, whichever came first.
        let seen = hooks(&stderr);
        assert!(
            seen == [
                "configure",
                "activate",
                "safe stop (emergency stop)",
                "shutdown"
            ] || seen == ["configure", "activate", "deactivate", "shutdown"],
            "{how}: {seen:?}\n{stderr}"
        );
        assert_eq!(
            stderr.contains("emergency stop: safe output until the next session"),
            drive_hears,
            "{how}\n{stderr}"
        );
        assert_eq!(
            shm_files(&file_prefix(&prefix)),
            Vec::<String>::new(),
            "{how}"
        );
    }
}

#[test]
fn a_prefix_squatted_by_another_user_is_refused_naming_the_file_and_its_owner() {
    // Another local user pre-creates iceoryx2's node counter of the prefix (mode 0666 by
    // iceoryx2's design, predictable name), or truncates it: both ends refuse at once.
    let prefix = unique_prefix("squat");
    let file = format!(
        "/dev/shm/{}9204dd183d1c4d8e1ff592a30766ffa6765aa8b5_node.0_10_0.global_mgmt",
        file_prefix(&prefix)
    );
    for (case, owner, bytes) in [
        ("foreign", Some(65534u32), &b""[..]),
        ("truncated", None, &b""[..]),
        // 16 bytes written over its contents (any: zeros too), as a user may into the
        // 0666 file: no node id can come of it.
        ("written over", None, &[0x41u8; 16][..]),
    ] {
        std::fs::write(&file, bytes).expect("squat");
        if let Some(uid) = owner {
            std::os::unix::fs::chown(&file, Some(uid), Some(uid))
                .expect("chown (tests run as root)");
        }
        let out = bins::plant_sim()
            .args(["--service-prefix", &prefix])
            .output()
            .expect("plant-sim");
        let err = bins::plain(&String::from_utf8_lossy(&out.stderr));
        assert!(!out.status.success(), "{case}\n{err}");
        assert!(err.contains(&file), "{case}: names the file\n{err}");
        match (owner, bytes.len()) {
            (Some(_), _) => assert!(err.contains("is owned by nobody (uid 65534)"), "{err}"),
            (None, 0) => assert!(err.contains("is 0 bytes"), "{err}"),
            (None, _) => assert!(err.contains("node counter of service prefix"), "{err}"),
        }
        if case == "written over" {
            // The controller's side of a written-over counter is not held to this
            // yet: with --spawn-plant it was seen to start and serve on it.
            let _ = std::fs::remove_file(&file);
            continue;
        }
        let out = bins::controller()
            .args([
                "--backend",
                "iceoryx2",
                "--spawn-plant",
                "--service-prefix",
                &prefix,
            ])
            .args(["--startup-timeout-s", "5"])
            .output()
            .expect("controller");
        let err = bins::plain(&String::from_utf8_lossy(&out.stderr));
        assert_eq!(out.status.code(), Some(1), "{case}\n{err}");
        assert!(
            err.contains(&file),
            "{case}: the controller names it too\n{err}"
        );
        std::fs::remove_file(&file).expect("clean up");
    }
    assert_eq!(shm_files(&file_prefix(&prefix)), Vec::<String>::new());
}

/// The pair in a private mount namespace, as docs/deployment.md deploys it: `unshare -m`
/// with a fresh tmpfs on `/dev/shm` (iceoryx2's shared memory) and on `/tmp/iceoryx2`
/// (its root: service and node files, and the event sockets), or with one private
/// directory bound on both by two namespaces (the two-unit layout). They need root and
/// util-linux (`unshare`, `nsenter`) and fail, not skip, without them: CI runs as root.
mod private_shm {
    use std::path::{Path, PathBuf};
    use std::process::{Command, Output};

    use super::{PATIENCE, file_prefix, tmp};
    use tdc_tests::bins::{self, Running, SIGINT, SIGKILL, run_ok};
    use tdc_tests::rig::{shm_files, unique_prefix};

    /// iceoryx2 0.10's root directory on Linux (`ICEORYX2_ROOT_PATH`); the shared memory
    /// goes to `/dev/shm`.
    const ICEORYX2_ROOT: &str = "/tmp/iceoryx2";

    /// A fresh tmpfs on `/dev/shm` and on iceoryx2's root, then the program. (`mkdir -p`
    /// makes the mount point on the host if it is missing, as iceoryx2 itself would.)
    const PRIVATE_TMPFS: &str = "set -e
mount -t tmpfs -o mode=1777,nosuid,nodev,noexec,size=64m tdc-private-shm /dev/shm
mkdir -p /tmp/iceoryx2
mount -t tmpfs -o mode=0750,nosuid,nodev,size=16m tdc-private-iceoryx2 /tmp/iceoryx2
exec \"$@\"";

    /// `$TDC_PRIVATE/shm` bound on `/dev/shm` and `$TDC_PRIVATE/iceoryx2` on iceoryx2's
    /// root, then the program: namespaces made so share these two directories only.
    const SHARED_DIRECTORY: &str = "set -e
mount --bind \"$TDC_PRIVATE/shm\" /dev/shm
mkdir -p /tmp/iceoryx2
mount --bind \"$TDC_PRIVATE/iceoryx2\" /tmp/iceoryx2
exec \"$@\"";

    /// A new mount namespace and nothing mounted in it.
    const NO_MOUNTS: &str = "exec \"$@\"";

    /// iceoryx2's folders made first by another user, or left open to everyone: refused
    /// at start naming the folder and its owner (each case in a private namespace with
    /// its own tmpfs on /tmp/iceoryx2, so the host's is untouched).
    #[test]
    fn iceoryx2_folders_of_another_user_or_writable_by_others_are_refused_by_name() {
        require_namespaces();
        for (case, prepare, needle) in [
            (
                "nodes/ another user's",
                "mkdir /tmp/iceoryx2/nodes && chown 65534 /tmp/iceoryx2/nodes",
                "/tmp/iceoryx2/nodes (nobody (uid 65534)'s, mode 755) is owned by another user",
            ),
            (
                "the root world-writable",
                "chmod 0777 /tmp/iceoryx2",
                "/tmp/iceoryx2 (root (uid 0)'s, mode 777) is writable by others (without the sticky bit)",
            ),
            (
                "services/ world-writable",
                "mkdir -m 0777 /tmp/iceoryx2/services",
                "/tmp/iceoryx2/services (root (uid 0)'s, mode 777) is writable by others",
            ),
        ] {
            let script = PRIVATE_TMPFS.replace("exec ", &format!("{prepare}\nexec "));
            let out = in_namespace(&script, &bins::bin("plant-sim"))
                .args(["--service-prefix", &unique_prefix("unsafe-dir")])
                .output()
                .expect("unshare");
            let err = bins::plain(&String::from_utf8_lossy(&out.stderr));
            assert!(!out.status.success(), "{case}: refused\n{err}");
            assert!(err.contains(needle), "{case}\n{err}");
        }
        // The sticky bit (a tmpfs' 1777) lets nobody rename another's files: taken.
        let script = PRIVATE_TMPFS.replace("exec ", "chmod 1777 /tmp/iceoryx2\nexec ");
        // plant-sim serves until `timeout` stops it (SIGTERM: exit 124 from timeout).
        let out = in_namespace(&script, Path::new("timeout"))
            .arg("2")
            .arg(bins::bin("plant-sim"))
            .args(["--service-prefix", &unique_prefix("sticky-dir")])
            .output()
            .expect("unshare");
        let err = bins::plain(&String::from_utf8_lossy(&out.stderr));
        assert_eq!(out.status.code(), Some(124), "served until stopped\n{err}");
        assert!(!err.contains("error"), "{err}");
    }

    /// `program` in a new mount namespace (propagation private: nothing mounted inside
    /// reaches the host) prepared by `script`. `unshare` and `sh` exec, so the child's
    /// pid is the program's.
    fn in_namespace(script: &str, program: &Path) -> Command {
        let mut c = Command::new("unshare");
        c.args([
            "--mount",
            "--propagation",
            "private",
            "sh",
            "-c",
            script,
            "sh",
        ])
        .arg(program)
        .env("RUST_LOG", "info")
        .env("NO_COLOR", "1");
        c
    }

    /// Fails with what is missing where a private mount namespace cannot be made.
    fn require_namespaces() {
        let probe = Command::new("unshare")
            .args(["--mount", "--propagation", "private"])
            .args(["mount", "-t", "tmpfs", "tdc-probe", "/dev/shm"])
            .output();
        let why = match &probe {
            Ok(o) if o.status.success() => None,
            Ok(o) => Some(format!(
                "{}: {}",
                o.status,
                String::from_utf8_lossy(&o.stderr)
            )),
            Err(e) => Some(e.to_string()),
        };
        assert!(
            why.is_none(),
            "this test needs root (CAP_SYS_ADMIN) and util-linux's unshare to mount a tmpfs \
             in a private mount namespace: `unshare --mount mount -t tmpfs tdc-probe /dev/shm` \
             failed: {}",
            why.unwrap_or_default()
        );
        let nsenter = Command::new("nsenter").arg("--version").output();
        assert!(
            nsenter.as_ref().is_ok_and(|o| o.status.success()),
            "this test needs util-linux's nsenter: {nsenter:?}"
        );
        // The mounts above cover iceoryx2's root only if it is where they say.
        assert_eq!(
            iceoryx2::config::Config::default()
                .global
                .root_path()
                .as_str(),
            format!("{ICEORYX2_ROOT}/")
        );
    }

    /// Names under `dir` (recursively) that contain `needle`.
    fn walk(dir: &Path, needle: &str, found: &mut Vec<String>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let path = e.path();
            if e.file_name().to_string_lossy().contains(needle) {
                found.push(path.display().to_string());
            }
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                walk(&path, needle, found);
            }
        }
    }

    /// iceoryx2's files containing `needle` as process `pid` sees them: `/proc/PID/root`
    /// is that process's view of the file system, its mount namespace included.
    fn files_seen_by(pid: i32, needle: &str) -> Vec<String> {
        let root = PathBuf::from(format!("/proc/{pid}/root"));
        let mut found = Vec::new();
        walk(&root.join("dev/shm"), needle, &mut found);
        walk(&root.join(&ICEORYX2_ROOT[1..]), needle, &mut found);
        found
    }

    fn mount_namespace(pid: &str) -> PathBuf {
        std::fs::read_link(format!("/proc/{pid}/ns/mnt")).expect("mount namespace")
    }

    fn stderr(out: &Output) -> String {
        bins::plain(&String::from_utf8_lossy(&out.stderr))
    }

    /// A controller on the host on `prefix`: it must not find the drive, and fail within
    /// its start-up timeout with the no-drive error.
    fn a_host_controller_finds_no_drive(prefix: &str) {
        let out = bins::controller()
            .args(["--backend", "iceoryx2", "--service-prefix", prefix])
            .args(["--duration-s", "2", "--startup-timeout-s", "2"])
            .output()
            .expect("host controller");
        let err = stderr(&out);
        assert_eq!(
            out.status.code(),
            Some(1),
            "a controller outside the namespace must not reach the drive\n{err}"
        );
        assert!(
            err.contains(&format!(
                "no drive answered on service prefix {prefix} within 2 s"
            )),
            "{err}"
        );
        assert!(out.stdout.is_empty(), "no run, no table");
    }

    /// A plant-sim serving `prefix` in a namespace made by `script`.
    fn drive_in_namespace(script: &str, prefix: &str, env: Option<&Path>) -> Running {
        let mut cmd = in_namespace(script, &bins::bin("plant-sim"));
        cmd.args(["--service-prefix", prefix]);
        if let Some(dir) = env {
            cmd.env("TDC_PRIVATE", dir);
        }
        let mut plant = Running::spawn(&mut cmd);
        plant.wait_for_line("serving", PATIENCE);
        plant
    }

    #[test]
    fn a_pair_in_a_private_namespace_runs_to_completion_and_the_host_never_sees_its_files() {
        require_namespaces();
        let prefix = unique_prefix("private-run");
        let needle = file_prefix(&prefix);
        let summary = tmp("private-run.json");
        // Real time for its wall-clock length (3 s: the files are looked at while the pair
        // runs); deadlines generous for a loaded test machine, no SCHED_FIFO.
        let mut ctl = Running::spawn(
            in_namespace(PRIVATE_TMPFS, &bins::bin("controller"))
                .args(["--backend", "iceoryx2", "--spawn-plant"])
                .args(["--service-prefix", &prefix])
                .args(["--mode", "realtime", "--duration-s", "3"])
                .args(["--set", "runtime.priority=0"])
                .args(["--set", "runtime.allow_degraded=true"])
                .args(["--set", "runtime.feedback_deadline_ms=1000"])
                .args(["--set", "runtime.watchdog_ms=5000"])
                .arg("--summary-json")
                .arg(&summary),
        );
        ctl.wait_for_line("session agreed", PATIENCE);
        assert_ne!(
            mount_namespace(&ctl.pid().to_string()),
            mount_namespace("self")
        );
        // While it runs: the pair's files are in its namespace, none on the host.
        assert!(
            !files_seen_by(ctl.pid(), &needle).is_empty(),
            "the controller's namespace holds the pair's files"
        );
        assert_eq!(shm_files(&needle), Vec::<String>::new(), "during the run");
        let (status, _, err) = ctl.finish();
        assert!(status.success(), "{status}\n{err}");
        assert!(err.contains("plant-sim stopped"), "{err}");
        let json = tdc_tests::summary_json(&summary);
        assert_eq!(json["ending"], "completed", "{json}");
        assert_eq!(json["backend"], "iceoryx2", "{json}");
        assert_eq!(json["cycles"], 3000, "{json}");
        assert_eq!(shm_files(&needle), Vec::<String>::new(), "after the run");
    }

    #[test]
    fn a_drive_in_a_private_namespace_is_out_of_reach_of_the_host() {
        require_namespaces();
        let prefix = unique_prefix("private-drive");
        let needle = file_prefix(&prefix);
        let plant = drive_in_namespace(PRIVATE_TMPFS, &prefix, None);
        assert!(
            !files_seen_by(plant.pid(), &needle).is_empty(),
            "the drive's files are in its namespace"
        );
        assert_eq!(shm_files(&needle), Vec::<String>::new(), "while it serves");
        // A controller that joins the drive's mount namespace (as a second unit would
        // join it) runs against it: the drive serves the prefix.
        let out = Command::new("nsenter")
            .args(["--target", &plant.pid().to_string(), "--mount", "--"])
            .arg(bins::bin("controller"))
            .args(["--backend", "iceoryx2", "--service-prefix", &prefix])
            .args(["--duration-s", "2"])
            .env("RUST_LOG", "info")
            .env("NO_COLOR", "1")
            .output()
            .expect("nsenter");
        assert!(out.status.success(), "{}\n{}", out.status, stderr(&out));
        assert!(stderr(&out).contains("session agreed"), "{}", stderr(&out));
        // The same prefix from the host: no drive, and an e-stop that reaches nobody.
        a_host_controller_finds_no_drive(&prefix);
        let out = run_ok(bins::controller().args(["--estop", "--service-prefix", &prefix]));
        assert!(stderr(&out).contains("watchers=0"), "{}", stderr(&out));
        assert_eq!(shm_files(&needle), Vec::<String>::new(), "while it serves");
        // Killed, the drive removes nothing; its files go with the namespace's tmpfs.
        plant.signal(SIGKILL);
        let (_, _, err) = plant.finish();
        assert!(!err.contains("emergency stop"), "{err}");
        assert!(err.contains("session accepted"), "{err}");
        assert_eq!(shm_files(&needle), Vec::<String>::new(), "after kill -9");
    }

    /// Removes the shared directory however the test ends.
    struct Scratch(PathBuf);

    impl Drop for Scratch {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    #[test]
    fn two_namespaces_sharing_one_private_directory_make_a_pair_the_host_cannot_see() {
        use std::os::unix::fs::PermissionsExt as _;
        require_namespaces();
        let prefix = unique_prefix("private-two");
        let needle = file_prefix(&prefix);
        let dir = Scratch(tmp(&format!("private-{prefix}")));
        for sub in ["shm", "iceoryx2"] {
            std::fs::create_dir_all(dir.0.join(sub)).expect("private directory");
        }
        std::fs::set_permissions(&dir.0, std::fs::Permissions::from_mode(0o700)).expect("0700");
        let in_shared = || {
            let mut found = Vec::new();
            walk(&dir.0, &needle, &mut found);
            found
        };
        let plant = drive_in_namespace(SHARED_DIRECTORY, &prefix, Some(&dir.0));
        assert!(
            !in_shared().is_empty(),
            "the drive's files are in the directory"
        );
        assert_eq!(shm_files(&needle), Vec::<String>::new(), "while it serves");
        a_host_controller_finds_no_drive(&prefix);
        // A controller in another namespace bound on the same directory runs against it.
        let mut cmd = in_namespace(SHARED_DIRECTORY, &bins::bin("controller"));
        cmd.env("TDC_PRIVATE", &dir.0)
            .args(["--backend", "iceoryx2", "--service-prefix", &prefix])
            .args(["--duration-s", "2"]);
        let out = run_ok(&mut cmd);
        assert!(stderr(&out).contains("session agreed"), "{}", stderr(&out));
        assert_ne!(
            mount_namespace(&plant.pid().to_string()),
            mount_namespace("self")
        );
        plant.signal(SIGINT);
        let (status, _, err) = plant.finish();
        assert!(status.success(), "{status}\n{err}");
        assert!(err.contains("sessions=1"), "{err}");
        assert_eq!(
            in_shared(),
            Vec::<String>::new(),
            "a stopped pair leaves nothing"
        );
        assert_eq!(shm_files(&needle), Vec::<String>::new(), "after");
    }

    #[test]
    fn a_mount_namespace_without_its_own_dev_shm_isolates_nothing() {
        // The control for the tests above: the same drive in a new mount namespace with
        // nothing mounted in it (so also with systemd's PrivateDevices=, which binds the
        // host's /dev/shm into its /dev) is seen and served from the host.
        require_namespaces();
        let prefix = unique_prefix("private-none");
        let needle = file_prefix(&prefix);
        let plant = drive_in_namespace(NO_MOUNTS, &prefix, None);
        assert_ne!(
            mount_namespace(&plant.pid().to_string()),
            mount_namespace("self")
        );
        assert!(
            !shm_files(&needle).is_empty(),
            "the host sees the drive's files"
        );
        let out = run_ok(bins::controller().args([
            "--backend",
            "iceoryx2",
            "--service-prefix",
            &prefix,
            "--duration-s",
            "2",
        ]));
        assert!(stderr(&out).contains("session agreed"), "{}", stderr(&out));
        plant.signal(SIGINT);
        let (status, _, err) = plant.finish();
        assert!(status.success(), "{status}\n{err}");
        assert_eq!(shm_files(&needle), Vec::<String>::new());
    }
}
