//! `controller --trajectory FILE.csv`: a waypoint trajectory as a finite run through
//! the same execution code (the plan, its envelope check before anything moves, the
//! path and goal tolerances every cycle), with the real binaries.
//!
//! Build the binaries first (see `tdc_tests::bins`).

use std::path::PathBuf;

use hal::ipc::IpcConfig;
use tdc_tests::bins;
use tdc_tests::rig::{shm_files, unique_prefix};

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tdc-trajectory-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    dir.join(name)
}

/// Three waypoints about the 3-DOF arm's home (0, π/4, π), back to it at 6 s.
const ARM: &str = "t_s,waist,shoulder,elbow
2.0,0.05,0.75,3.18
4.0,0.0,0.82,3.11
6.0,0.0,0.7853981633974483,3.141592653589793
";

fn write(name: &str, text: &str) -> PathBuf {
    let path = tmp(name);
    std::fs::write(&path, text).expect("trajectory file");
    path
}

/// Runs the arm on `file` (lockstep), over iceoryx2 with plant-sim as a child if
/// `prefix` is given; returns (exit code, log, summary, recording).
fn run(
    file: &PathBuf,
    prefix: Option<&str>,
    name: &str,
    extra: &[&str],
) -> (Option<i32>, String, serde_json::Value, Vec<u8>) {
    let record = tmp(&format!("{name}.rec.csv"));
    let summary = tmp(&format!("{name}.json"));
    let mut cmd = bins::controller();
    cmd.args(["--preset", "faraman-at2", "--trajectory"])
        .arg(file)
        .arg("--record")
        .arg(&record)
        .arg("--summary-json")
        .arg(&summary);
    for e in extra {
        cmd.args(["--set", e]);
    }
    if let Some(p) = prefix {
        cmd.args([
            "--backend",
            "iceoryx2",
            "--spawn-plant",
            "--service-prefix",
            p,
        ]);
    }
    let out = cmd.output().expect("controller");
    let log = bins::plain(&String::from_utf8_lossy(&out.stderr));
    let json = std::fs::read_to_string(&summary)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(serde_json::Value::Null);
    let rec = std::fs::read(&record).unwrap_or_default();
    if let Some(p) = prefix {
        assert_eq!(
            shm_files(&IpcConfig::new(p).file_prefix()),
            Vec::<String>::new()
        );
    }
    (out.status.code(), log, json, rec)
}

#[test]
fn a_trajectory_file_runs_on_the_arm_within_its_tolerance_bit_identically_on_both_backends() {
    let file = write("arm.csv", ARM);
    let (code, log, json, in_process) = run(&file, None, "arm-in-process", &[]);
    assert_eq!(code, Some(0), "{log}");
    assert_eq!(json["ending"], "completed");
    let t = &json["trajectory"];
    assert_eq!(t["result"], "succeeded", "{json}");
    assert_eq!(t["waypoints"], 3);
    // The goal is reached at the last waypoint's time (6 s) or within goal_time_s.
    let at = t["cycle"].as_u64().expect("cycle");
    assert!((6000..=7000).contains(&at), "goal at cycle {at}");
    // Within the path tolerance (default: half of following_error_max, 0.025 rad)
    // everywhere, and much better than it: TDCGE on the arm.
    for j in json["joints"].as_array().expect("joints") {
        let e = j["max_abs_error"].as_f64().expect("error");
        assert!(e < 0.001, "{}: {e} rad", j["name"]);
    }
    // The recorded reference passes through the waypoints.
    let text = String::from_utf8(in_process.clone()).expect("csv");
    let row = text
        .lines()
        .find(|l| l.starts_with("4001,4000,"))
        .expect("the row at t = 4 s");
    let f: Vec<f64> = row
        .split(',')
        .take(18)
        .map(|x| x.parse().expect("number"))
        .collect();
    assert!(
        (f[3] - 0.0).abs() < 1e-12 && (f[8] - 0.82).abs() < 1e-12 && (f[13] - 3.11).abs() < 1e-12,
        "{row}"
    );
    // The same run over iceoryx2 with plant-sim apart: the same bytes.
    let prefix = unique_prefix("trajectory-arm");
    let (code, log, _, over_ipc) = run(&file, Some(&prefix), "arm-iceoryx2", &[]);
    assert_eq!(code, Some(0), "{log}");
    assert!(in_process == over_ipc, "the recordings differ");
}

#[test]
fn a_trajectory_file_waits_for_a_slow_enable_and_then_runs_as_after_a_prompt_one() {
    // The drive takes 50 ms to enable: the plan begins after it, so its goal comes 50
    // periods later and the tracking is that of a prompt enable.
    let file = write("arm-slow-enable.csv", ARM);
    let (code, log, json, rec) = run(
        &file,
        None,
        "arm-slow-enable",
        &["plant.enable_delay_s=0.05"],
    );
    assert_eq!(code, Some(0), "{log}");
    assert_eq!(json["trajectory"]["result"], "succeeded", "{json}");
    let (_, _, prompt, _) = run(&file, None, "arm-prompt-enable", &[]);
    let at = |j: &serde_json::Value| j["trajectory"]["cycle"].as_u64().expect("cycle");
    assert_eq!(at(&json), at(&prompt) + 50, "{json}");
    let text = String::from_utf8(rec).expect("csv");
    let enabling = text.lines().filter(|l| l.ends_with(",enabling")).count();
    assert_eq!(enabling, 50);
    for (a, b) in json["joints"]
        .as_array()
        .expect("joints")
        .iter()
        .zip(prompt["joints"].as_array().expect("joints"))
    {
        let (slow, fast) = (
            a["max_abs_error"].as_f64().expect("error"),
            b["max_abs_error"].as_f64().expect("error"),
        );
        assert!(
            slow < 0.001 && slow < 1.5 * fast,
            "{}: {slow} against {fast}",
            a["name"]
        );
    }
}

#[test]
fn a_trajectory_outside_the_envelope_is_refused_with_its_reason_and_nothing_moves() {
    // The elbow to 3.6 rad: past its soft limit (home ± 2 × 10°).
    let file = write(
        "far.csv",
        "t_s,waist,shoulder,elbow\n3.0,0.0,0.7853981633974483,3.6\n",
    );
    let prefix = unique_prefix("trajectory-far");
    let (code, log, _, rec) = run(&file, Some(&prefix), "far", &[]);
    assert_eq!(code, Some(1), "{log}");
    assert!(
        log.contains("elbow (axis 2): position (or where it could stop)")
            && log.contains("is above position_max"),
        "{log}"
    );
    // The drive's session was agreed, never activated: nothing moved.
    assert!(log.contains("lifecycle: configure"), "{log}");
    assert!(!log.contains("lifecycle: activate"), "{log}");
    let text = String::from_utf8(rec).unwrap_or_default();
    assert!(text.lines().count() <= 1, "no cycle was recorded: {text}");
    // The recording may not overwrite the trajectory it follows.
    let out = bins::controller()
        .args(["--preset", "faraman-at2", "--trajectory"])
        .arg(&file)
        .arg("--record")
        .arg(&file)
        .output()
        .expect("controller");
    assert_eq!(out.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("is the trajectory file"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        std::fs::read_to_string(&file)
            .expect("kept")
            .contains("3.6"),
        "the file is intact"
    );
    // And a malformed file names its line and column.
    let bad = write("bad.csv", "t_s,waist,shoulder,elbow\n1.0,0.0,x,3.1\n");
    let (code, log, _, _) = run(&bad, None, "bad", &[]);
    assert_eq!(code, Some(1));
    assert!(
        log.contains("bad.csv: line 2, column shoulder: \"x\" is not a number"),
        "{log}"
    );
}

#[test]
fn a_disturbance_that_breaks_the_path_tolerance_aborts_with_a_controlled_stop() {
    // A 2 N·m step on the shoulder at 3 s against a 0.5 mrad path tolerance: the
    // trajectory is aborted with the reason, the reference brought to rest, the drive
    // disabled.
    let file = write("push.csv", ARM);
    let prefix = unique_prefix("trajectory-push");
    let (code, log, json, _) = run(
        &file,
        Some(&prefix),
        "push",
        &[
            "controller.joint.1.path_tolerance=0.0005",
            r#"plant.fault=[{kind="torque_step", axis=1, at_s=3.0, duration_s=2.0, value=20.0}]"#,
        ],
    );
    assert_eq!(code, Some(2), "{log}");
    assert_eq!(json["ending"], "fault");
    let t = &json["trajectory"];
    assert_eq!(t["result"], "aborted", "{json}");
    assert!(
        t["reason"]
            .as_str()
            .is_some_and(|r| r.contains("axis 1 path_tolerance")),
        "{json}"
    );
    let at = t["cycle"].as_u64().expect("cycle");
    assert!((3000..3500).contains(&at), "aborted at cycle {at}");
    let causes: Vec<&str> = json["supervisor"]["transitions"]
        .as_array()
        .expect("transitions")
        .iter()
        .map(|t| t["to"].as_str().expect("to"))
        .collect();
    assert_eq!(
        causes,
        ["enabling", "enabled", "stopping", "faulted"],
        "{json}"
    );
    assert!(log.contains("lifecycle: deactivate"), "{log}");
}

/// A serving in-process controller, a few cycles in, streaming.
fn streaming() -> controller::Controller<hal::InProcess<plant_sim::SimPlant>> {
    let p = tdc_tests::preset("faraman-at2", &[]);
    let mut ctl = tdc_tests::in_process(&p);
    ctl.serve();
    for _ in 0..5 {
        ctl.cycle(&controller::NoClock).expect("holding");
    }
    assert_eq!(ctl.stream(), Ok(false), "nothing was running");
    ctl
}

fn setpoint_at(ctl: &controller::Controller<hal::InProcess<plant_sim::SimPlant>>) -> api::Setpoint {
    let r = ctl.last_reference();
    api::Setpoint {
        seq: 1,
        goal: 7,
        axes: 3,
        pos: r.pos,
        ..api::Setpoint::default()
    }
}

#[test]
fn a_setpoint_is_the_next_reference_and_a_bad_one_aborts_the_stream_into_a_controlled_stop() {
    use controller::envelope::Limit;
    // A good one: the next cycle tracks it exactly.
    let mut ctl = streaming();
    let mut sp = setpoint_at(&ctl);
    // From rest: within a period's speed (0.44 mrad) and acceleration (1.65 mrad/s).
    sp.pos[0] += 1e-6;
    sp.vel[0] = 1e-3;
    assert_eq!(ctl.setpoint(&sp), Ok(()));
    let rec = ctl.cycle(&controller::NoClock).expect("cycle");
    assert_eq!(rec.reference[0], sp.pos[0]);
    // Bad ones: each refused naming its axis, the stream aborted, a controlled stop.
    for (what, axis, edit) in [
        (
            "a jump",
            0,
            (|s: &mut api::Setpoint| s.pos[0] += 0.01) as fn(&mut api::Setpoint),
        ),
        ("too fast", 1, |s| s.vel[1] = 10.0),
        ("a velocity step", 0, |s| s.vel[0] = 0.01),
        ("not finite", 2, |s| s.acc[2] = f64::NAN),
        ("past the soft limit", 2, |s| s.pos[2] = 100.0),
    ] {
        let mut ctl = streaming();
        let mut sp = setpoint_at(&ctl);
        edit(&mut sp);
        let trip = ctl.setpoint(&sp).expect_err(what);
        assert_eq!((trip.limit, trip.axis), (Limit::Setpoint, axis), "{what}");
        assert!(
            matches!(ctl.goal(), controller::cycle::Goal::Aborted(t) if t.limit == Limit::Setpoint),
            "{what}"
        );
        assert!(!ctl.streaming(), "{what}: no further setpoint is taken");
        let rec = ctl.cycle(&controller::NoClock).expect("the stop runs");
        assert_eq!(rec.state, controller::supervisor::State::Stopping, "{what}");
    }
    // None for longer than the timeout (20 periods): aborted the same way.
    let mut ctl = streaming();
    let mut k = 0;
    let trip = loop {
        k += 1;
        ctl.cycle(&controller::NoClock).expect("cycle");
        if let controller::cycle::Goal::Aborted(t) = ctl.goal() {
            break t;
        }
        assert!(k < 100, "no timeout");
    };
    assert_eq!(trip.limit, Limit::SetpointTimeout);
    // The stream's first cycle holds (gap 0); the cycle 21 periods on is the first
    // whose gap, 0.021 s, passes the 0.02 s timeout.
    assert_eq!(
        k, 22,
        "21 periods after the stream began without a setpoint"
    );
}
