//! The controller as a service other processes watch: its state stream and `tdcctl`,
//! with the real binaries.
//!
//! Build the binaries first (see `tdc_tests::bins`).

use std::path::PathBuf;
use std::time::Duration;

use api::ipc::stream::{MAX_MONITORS, StateMonitor};
use hal::ipc::IpcConfig;
use tdc_tests::bins::{self, Running};
use tdc_tests::rig::{shm_files, unique_prefix};

const PATIENCE: Duration = Duration::from_secs(60);

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tdc-service-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    dir.join(name)
}

/// The JSON lines a `tdcctl watch --json` printed.
fn samples(stdout: &str) -> Vec<serde_json::Value> {
    stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}

#[test]
fn the_state_stream_reaches_every_monitor_and_a_frozen_one_holds_nothing_up() {
    // A 3 s real-time run over iceoryx2 watched by three monitors, each reading every
    // sample; one of them is frozen (SIGSTOP) for a second. The run is not held up by
    // it (it completes, with the loop's timing in the summary), the two others see the
    // cycles in order, and the frozen one counts what it lost.
    let prefix = unique_prefix("state-stream");
    let summary = tmp("stream.json");
    let mut ctl = Running::spawn(
        bins::controller()
            .args(["--backend", "iceoryx2", "--spawn-plant"])
            .args(["--service-prefix", &prefix])
            .args(["--mode", "realtime", "--duration-s", "3"])
            .args(["--set", "runtime.allow_degraded=true"])
            .args(["--set", "runtime.feedback_deadline_ms=1000"])
            // and a drive watchdog past this VM's pauses (the default is 50 ms)
            .args(["--set", "runtime.watchdog_ms=2000"])
            .arg("--summary-json")
            .arg(&summary),
    );
    ctl.wait_for_line("session agreed", PATIENCE);
    // Each monitor writes to a file (a pipe nobody reads would hold it up itself).
    let watch = |k: usize| {
        let out = std::fs::File::create(tmp(&format!("watch-{k}.jsonl"))).expect("out");
        bins::tdcctl()
            .args(["--service-prefix", &prefix, "--json", "watch"])
            .args(["--interval-ms", "0", "--idle-s", "2"])
            .stdout(out)
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("tdcctl")
    };
    let mut monitors = [watch(0), watch(1), watch(2)];
    std::thread::sleep(Duration::from_millis(500));
    let frozen = monitors[2].id() as i32;
    let kill = |sig: &str| {
        let ok = std::process::Command::new("kill")
            .args([sig, &frozen.to_string()])
            .status()
            .expect("kill");
        assert!(ok.success());
    };
    kill("-STOP");
    std::thread::sleep(Duration::from_millis(1000));
    kill("-CONT");
    let (status, _, log) = ctl.finish();
    assert_eq!(status.code(), Some(0), "{log}");
    let json = tdc_tests::summary_json(&summary);
    assert_eq!(json["ending"], "completed");
    let cycles = json["cycles"].as_u64().expect("cycles");
    for (k, m) in monitors.iter_mut().enumerate() {
        let status = m.wait().expect("monitor");
        assert!(status.success(), "monitor {k}");
        let out = std::fs::read_to_string(tmp(&format!("watch-{k}.jsonl"))).expect("out");
        let s = samples(&out);
        assert!(s.len() > 500, "monitor {k}: {} samples", s.len());
        for w in s.windows(2) {
            let (a, b) = (&w[0], &w[1]);
            assert!(
                b["seq"].as_u64() > a["seq"].as_u64(),
                "monitor {k}: in order"
            );
            assert!(b["cycle"].as_u64() > a["cycle"].as_u64());
        }
        let mid = &s[s.len() / 2];
        assert_eq!(mid["state"], "enabled", "{mid}");
        assert_eq!(mid["joints"][0]["name"], "joint1");
        let e = mid["joints"][0]["error"].as_f64().expect("error");
        assert!(e.abs() < 0.01, "tracking: {e}");
        let lost = s.last().expect("last")["lost"].as_u64().expect("lost");
        if k == 2 {
            // Frozen a second at 1 kHz against a 256-sample buffer.
            assert!(lost > 500, "the frozen monitor lost {lost}");
        } else {
            assert!(
                s.len() as u64 + lost + 50 >= cycles.min(2500),
                "monitor {k}: {} samples, {lost} lost, {cycles} cycles",
                s.len()
            );
        }
    }
    assert_eq!(
        shm_files(&IpcConfig::new(&prefix).file_prefix()),
        Vec::<String>::new()
    );
}

#[test]
fn tdcctl_status_says_why_it_has_nothing_and_a_ninth_monitor_is_refused() {
    let prefix = unique_prefix("tdcctl-status");
    let out = bins::tdcctl()
        .args(["--service-prefix", &prefix, "status", "--timeout-s", "0.3"])
        .output()
        .expect("tdcctl");
    assert_eq!(out.status.code(), Some(4), "nothing done");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!(
            "no controller published its state on service prefix {prefix} within 0.3 s"
        )),
        "{err}"
    );
    let config = IpcConfig::new(&prefix);
    let held: Vec<StateMonitor> = (0..MAX_MONITORS)
        .map(|_| StateMonitor::open(&config).expect("a monitor"))
        .collect();
    let out = bins::tdcctl()
        .args(["--service-prefix", &prefix, "status", "--timeout-s", "0.3"])
        .output()
        .expect("tdcctl");
    assert_eq!(out.status.code(), Some(4));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("at most 8 monitors watch at once"), "{err}");
    drop(held);
    let out = bins::tdcctl()
        .args(["--service-prefix", &prefix, "status", "--timeout-s", "-1"])
        .output()
        .expect("tdcctl");
    assert!(!out.status.success());
    assert_eq!(shm_files(&config.file_prefix()), Vec::<String>::new());
}

/// A serving controller (real time, plant-sim as its child) recording to a CSV.
struct Serving {
    ctl: Running,
    prefix: String,
    record: PathBuf,
}

fn serve(name: &str, preset: &str, extra: &[&str]) -> Serving {
    serve_into(name, preset, extra, "csv")
}

/// [`serve`], recording to a file of this extension (`csv` or `mcap`).
fn serve_into(name: &str, preset: &str, extra: &[&str], ext: &str) -> Serving {
    let prefix = unique_prefix(&format!("serve-{name}"));
    let record = tmp(&format!("serve-{name}.{ext}"));
    let mut cmd = bins::controller();
    cmd.args([
        "--preset",
        preset,
        "--serve",
        "--backend",
        "iceoryx2",
        "--spawn-plant",
    ])
    .args(["--service-prefix", &prefix, "--mode", "realtime"])
    .args(["--set", "runtime.allow_degraded=true"])
    .args(["--set", "runtime.feedback_deadline_ms=1000"])
    // and a drive watchdog past this VM's pauses (the default is 50 ms)
    .args(["--set", "runtime.watchdog_ms=2000"])
    .arg("--record")
    .arg(&record);
    for e in extra {
        cmd.args(["--set", e]);
    }
    let mut ctl = Running::spawn(&mut cmd);
    ctl.wait_for_line("serving: holding position", PATIENCE);
    Serving {
        ctl,
        prefix,
        record,
    }
}

impl Serving {
    fn tdcctl(&self, args: &[&str]) -> (Option<i32>, String, String) {
        let out = bins::tdcctl()
            .args(["--service-prefix", &self.prefix])
            .args(args)
            .output()
            .expect("tdcctl");
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    }

    fn status(&self) -> serde_json::Value {
        let (code, out, err) = self.tdcctl(&["--json", "status"]);
        assert_eq!(code, Some(0), "{err}");
        serde_json::from_str(out.trim()).expect("status JSON")
    }

    /// Ctrl-C: a controlled stop, the drive disabled; then the recording's text, and
    /// nothing left in /dev/shm.
    fn finish_text(self) -> String {
        let record = self.finish_file();
        std::fs::read_to_string(&record).expect("recording")
    }

    /// [`finish_text`](Self::finish_text)'s checks; the recording's path.
    fn finish_file(self) -> PathBuf {
        self.ctl.signal(bins::SIGINT);
        let (status, _, log) = self.ctl.finish();
        assert_eq!(status.code(), Some(130), "{log}");
        assert_eq!(
            shm_files(&IpcConfig::new(&self.prefix).file_prefix()),
            Vec::<String>::new()
        );
        self.record
    }

    /// [`finish_text`](Self::finish_text), as the (cycle, reference) of axis `axis`.
    fn finish(self, axis: usize) -> Vec<(u64, f64)> {
        let text = self.finish_text();
        text.lines()
            .skip(1)
            .filter(|l| !l.starts_with('#'))
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                (
                    f[1].parse().expect("cycle"),
                    f[3 + 5 * axis].parse().expect("ref"),
                )
            })
            .collect()
    }
}

/// The result word and cycle of the last line `tdcctl` printed for a goal.
fn result(out: &str) -> (String, u64) {
    let last = out.lines().last().unwrap_or("");
    let mut words = last.split_whitespace();
    let word = words.next().unwrap_or("").to_owned();
    let cycle = last
        .split("at cycle ")
        .nth(1)
        .and_then(|c| c.split(|ch: char| !ch.is_ascii_digit()).next())
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    (word, cycle)
}

#[test]
fn a_served_arm_follows_a_trajectory_preempts_without_a_jump_and_refuses_what_leaves_its_envelope()
{
    let s = serve("arm", "faraman-at2", &[]);
    let status = s.status();
    assert_eq!(status["state"], "enabled", "{status}");
    assert_eq!(status["joints"][2]["name"], "elbow");
    // The drive's own bits, from the cycle's answer.
    assert_eq!(status["faults"], "none", "{status}");
    let drive = status["status"].as_str().unwrap_or("").to_lowercase();
    assert!(drive.contains("enabled"), "{status}");
    // A serving controller's status: its preset, digest and uptime.
    assert_eq!(status["preset"], "faraman-at2", "{status}");
    assert_eq!(
        status["digest"].as_str().map(str::len),
        Some(16),
        "{status}"
    );
    assert!(
        status["uptime_s"].as_f64().is_some_and(|u| u > 0.0),
        "{status}"
    );
    // A trajectory file, times from now, about the arm's home (0, π/4, π).
    let file = tmp("served.csv");
    std::fs::write(
        &file,
        "t_s,waist,shoulder,elbow\n1.0,0.03,0.80,3.16\n2.0,0.0,0.7853981633974483,3.141592653589793\n",
    )
    .expect("file");
    let (code, out, err) = s.tdcctl(&["trajectory", file.to_str().expect("path")]);
    assert_eq!(code, Some(0), "{out}{err}");
    assert!(out.starts_with("accepted at cycle"), "{out}");
    assert_eq!(result(&out).0, "succeeded", "{out}");
    // Outside the envelope (the elbow past its soft limit): refused, nothing moves.
    let before = s.status()["joints"][2]["reference"].as_f64().expect("ref");
    let (code, out, _) = s.tdcctl(&[
        "move",
        "--to",
        "0,0.7853981633974483,3.6",
        "--duration-s",
        "3",
    ]);
    assert_eq!(code, Some(1), "{out}");
    assert!(
        out.contains("refused") && out.contains("elbow (axis 2)") && out.contains("position_max"),
        "{out}"
    );
    std::thread::sleep(Duration::from_millis(200));
    let after = s.status()["joints"][2]["reference"].as_f64().expect("ref");
    assert!(
        (after - before).abs() < 1e-12,
        "moved from {before} to {after}"
    );
    // A move that names fewer joints than the arm has: refused before it is sent (a
    // joint left out would go to 0).
    let (code, _, err) = s.tdcctl(&["move", "--to", "0.1", "--duration-s", "2"]);
    assert_eq!(code, Some(4), "{err}");
    assert!(
        err.contains("--to gives 1 positions: the controller on")
            && err.contains("3 joints (waist, shoulder, elbow)"),
        "{err}"
    );
    // A 4 s move, preempted mid-way (0.9 s in) by another toward the other side.
    let first_out = tmp("first.txt");
    let mut first = bins::tdcctl()
        .args(["--service-prefix", &s.prefix, "move"])
        .args([
            "--to",
            "0.05,0.7853981633974483,3.141592653589793",
            "--duration-s",
            "4",
        ])
        .stdout(std::fs::File::create(&first_out).expect("out"))
        .spawn()
        .expect("tdcctl");
    std::thread::sleep(Duration::from_millis(900));
    // A negative first position: `--to=…` (clap would read `--to -0.03,…` as a flag).
    let (code, out, err) = s.tdcctl(&[
        "move",
        "--to=-0.03,0.7853981633974483,3.141592653589793",
        "--duration-s",
        "1.5",
    ]);
    assert_eq!(code, Some(0), "{out}{err}");
    assert_eq!(result(&out).0, "succeeded", "{out}");
    assert_eq!(first.wait().expect("first").code(), Some(3), "preempted");
    let first_text = std::fs::read_to_string(&first_out).expect("first out");
    let (word, at) = result(&first_text);
    assert_eq!(word, "preempted", "{first_text}");
    let rows = s.finish(0);
    // The waist's reference around the preemption: velocity and acceleration from the
    // recorded positions (the cycles say the time between: real-time skips happen).
    let k = rows
        .iter()
        .position(|r| r.0 >= at)
        .expect("the preemption recorded");
    let (v, a) = derivatives(&rows);
    let a_max = 2.0 * 10f64.to_radians() * 1.2566370614359172f64.powi(2) * 3.0;
    let dv_at = (k.saturating_sub(3)..(k + 3).min(v.len() - 1))
        .map(|i| (v[i + 1] - v[i]).abs())
        .fold(0.0, f64::max);
    let da_at = (k.saturating_sub(3)..(k + 3).min(a.len() - 1))
        .map(|i| (a[i + 1] - a[i]).abs())
        .fold(0.0, f64::max);
    eprintln!(
        "preemption at cycle {at}: largest |Δv| {dv_at:.3e} rad/s, |Δa| {da_at:.3e} rad/s² per cycle"
    );
    // Continuous: a cycle's change of velocity stays under a_max·L, and of acceleration
    // under 0.01 rad/s² (the moves accelerate at about 0.05 rad/s²: an acceleration
    // that jumped would change by that much, a velocity that jumped by 1e-2 rad/s).
    assert!(dv_at <= a_max * 1e-3, "a velocity jump: {dv_at}");
    assert!(da_at <= 0.01, "an acceleration jump: {da_at}");
}

/// Velocity and acceleration of (cycle, position) rows, per row, by differences over
/// the recorded time between (1 ms per cycle).
fn derivatives(rows: &[(u64, f64)]) -> (Vec<f64>, Vec<f64>) {
    let mut v = vec![0.0; rows.len()];
    for i in 1..rows.len() {
        let dt = (rows[i].0 - rows[i - 1].0).max(1) as f64 * 1e-3;
        v[i] = (rows[i].1 - rows[i - 1].1) / dt;
    }
    let mut a = vec![0.0; rows.len()];
    for i in 1..rows.len() {
        let dt = (rows[i].0 - rows[i - 1].0).max(1) as f64 * 1e-3;
        a[i] = (v[i] - v[i - 1]) / dt;
    }
    (v, a)
}

#[test]
fn a_disturbance_that_breaks_a_goals_path_tolerance_aborts_it_and_the_service_holds() {
    // The pendulum, a 2 mrad path tolerance, a 150 N·m push (past the 100 N·m the drive
    // gives: the law cannot reject it) from t = 3 s for 30 ms (and a feedback_step_max
    // that lets the pushed axis move fast: not this test's subject): a
    // move under way then is aborted with the reason, a controlled stop brings
    // the reference to rest, the service holds there (enabled, not faulted), and a
    // move after the push succeeds.
    let s = serve(
        "push",
        "pendulum",
        &[
            "controller.joint.0.path_tolerance=0.002",
            "controller.joint.0.feedback_step_max=0.01",
            r#"plant.fault=[{kind="torque_step", at_s=3.0, duration_s=0.03, value=130.0}]"#,
        ],
    );
    // A long move begun early: the push at drive time 3 s lands inside it however
    // slowly this machine starts tdcctl.
    std::thread::sleep(Duration::from_millis(300));
    let (code, out, err) = s.tdcctl(&["move", "--to", "0.1", "--duration-s", "8"]);
    assert_eq!(code, Some(2), "{out}{err}");
    assert!(
        out.contains("aborted") && out.contains("axis 0 path_tolerance"),
        "{out}"
    );
    std::thread::sleep(Duration::from_millis(800));
    let status = s.status();
    assert_eq!(status["state"], "enabled", "holding, not faulted: {status}");
    let (code, out, err) = s.tdcctl(&["move", "--to", "0.0", "--duration-s", "1"]);
    assert_eq!(code, Some(0), "{out}{err}");
    assert_eq!(result(&out).0, "succeeded");
    let (code, out, _) = s.tdcctl(&["stop"]);
    assert_eq!(code, Some(0));
    assert_eq!(result(&out).0, "stopped", "{out}");
    let rows = s.finish(0);
    assert!(rows.len() > 3000);
}

#[test]
fn a_goal_running_when_the_controller_stops_is_answered_not_left_waiting() {
    let s = serve("ctrl-c", "pendulum", &[]);
    let mut long = bins::tdcctl()
        .args(["--service-prefix", &s.prefix, "move"])
        .args(["--to", "0.1", "--duration-s", "10"])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("tdcctl");
    std::thread::sleep(Duration::from_millis(800));
    let _ = s.finish(0);
    let status = long.wait().expect("tdcctl");
    let mut out = String::new();
    std::io::Read::read_to_string(&mut long.stdout.take().expect("stdout"), &mut out)
        .expect("stdout");
    assert_eq!(status.code(), Some(2), "aborted\n{out}");
    assert!(
        out.contains("aborted") && out.contains("the controller stopped serving"),
        "{out}"
    );
}

#[test]
fn a_gain_set_while_moving_holds_from_its_cycle_without_a_jump_and_a_bad_one_is_refused_as_set_is()
{
    let s = serve("retune", "faraman-at2", &[]);
    let (code, before, err) = s.tdcctl(&["get", "controller.joint.1.natural_frequency_rad_s"]);
    assert_eq!(code, Some(0), "{err}");
    let omega: f64 = before
        .split_whitespace()
        .next()
        .expect("value")
        .parse()
        .expect("number");
    // The shoulder moving (it carries the arm's weight: its command changes every cycle).
    let mut mover = bins::tdcctl()
        .args(["--service-prefix", &s.prefix, "move"])
        .args(["--to", "0,0.9,3.141592653589793", "--duration-s", "2"])
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("tdcctl");
    std::thread::sleep(Duration::from_millis(800));
    let set = format!("controller.joint.1.natural_frequency_rad_s={}", omega * 1.5);
    let (code, out, err) = s.tdcctl(&["set", &set]);
    assert_eq!(code, Some(0), "{out}{err}");
    assert!(out.starts_with(&set), "{out}");
    let at: u64 = out
        .split("(cycle ")
        .nth(1)
        .and_then(|c| c.trim_end().strip_suffix(')'))
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("no cycle in {out:?}"));
    // An invalid set: refused with the words `--set` gets at start-up, nothing changed.
    let bad = "controller.joint.1.mbar=-1";
    let (code, _, refusal) = s.tdcctl(&["set", bad]);
    assert_eq!(code, Some(1), "{refusal}");
    let cli = bins::controller()
        .args(["--preset", "faraman-at2", "--set", bad])
        .output()
        .expect("controller");
    let cli_err = String::from_utf8_lossy(&cli.stderr);
    let words = cli_err
        .lines()
        .find_map(|l| l.strip_prefix("error: "))
        .expect("the command line's error");
    assert_eq!(refusal.trim(), format!("refused: {words}"));
    let (_, mbar, _) = s.tdcctl(&["get", "controller.joint.1.mbar"]);
    assert!(mbar.starts_with("0.024 "), "unchanged: {mbar}");
    let (_, now, _) = s.tdcctl(&["get", "controller.joint.1.natural_frequency_rad_s"]);
    assert!(now.starts_with(&format!("{} ", omega * 1.5)), "{now}");
    assert_eq!(
        mover.wait().expect("move").code(),
        Some(0),
        "the move succeeded"
    );
    let text = s.finish_text();
    // Recorded where it took effect.
    let note = format!("# set cycle={at} ");
    let line = text
        .lines()
        .find(|l| l.starts_with(&note))
        .unwrap_or_else(|| panic!("no `{note}` line"));
    assert!(
        line.contains(&set) && line.contains(&format!("(was {omega:?})")),
        "{line}"
    );
    // The shoulder's command (column 3 + 5·1 + 3) across the change, against the
    // largest step of the 200 cycles before it.
    let rows: Vec<(u64, f64)> = text
        .lines()
        .skip(1)
        .filter(|l| !l.starts_with('#'))
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[1].parse().expect("cycle"), f[11].parse().expect("cmd"))
        })
        .collect();
    let k = rows
        .iter()
        .position(|r| r.0 == at)
        .expect("the cycle recorded");
    let step = |i: usize| (rows[i].1 - rows[i - 1].1).abs();
    let normal = (k - 200..k).map(step).fold(0.0, f64::max);
    let across = step(k).max(step(k + 1));
    eprintln!(
        "command step across the set {across:.3e}, largest of the 200 cycles before {normal:.3e}"
    );
    assert!(normal > 0.0, "the shoulder's command moved before the set");
    assert!(
        across <= normal,
        "the set stepped the command by {across:e}, a normal cycle by at most {normal:e}"
    );
}

#[test]
fn streamed_setpoints_are_followed_and_a_stream_that_stops_coming_ends_in_a_controlled_stop() {
    // A timeout past this VM's pauses of an unpinned 1 kHz client (the default is 20 ms).
    let s = serve(
        "stream",
        "faraman-at2",
        &["controller.setpoint_timeout_s=0.25"],
    );
    let home = "0.7853981633974483,3.141592653589793";
    // A planner streaming at 1 kHz: the waist to 0.05 rad in 1 s, then a stop.
    let (code, out, err) = s.tdcctl(&[
        "stream",
        "--to",
        &format!("0.05,{home}"),
        "--duration-s",
        "1",
    ]);
    assert_eq!(code, Some(0), "{out}{err}");
    let words: Vec<&str> = out
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .collect();
    assert_eq!(words, ["accepted", "preempted", "stopped"], "{out}");
    let waist = s.status()["joints"][0]["reference"].as_f64().expect("ref");
    assert!(
        (waist - 0.05).abs() < 1e-3,
        "the stream's end held: {waist}"
    );
    // Setpoints that stop coming half-way: the stream's timeout, a controlled stop, an
    // aborted stream with the reason; the controller holds, enabled.
    let (code, out, err) = s.tdcctl(&[
        "stream",
        "--to",
        &format!("0.0,{home}"),
        "--duration-s",
        "1",
        "--stop-after-s",
        "0.5",
    ]);
    assert_eq!(code, Some(2), "{out}{err}");
    let (word, aborted_at) = result(&out);
    assert_eq!(word, "aborted", "{out}");
    assert!(out.contains("setpoint_timeout_s"), "{out}");
    std::thread::sleep(Duration::from_millis(600));
    assert_eq!(s.status()["state"], "enabled");
    let rows = s.finish(0);
    // Followed without a jump: the waist's reference moved less per period than its
    // speed bound allows (0.4386 rad/s, 0.44 mrad a period), over the whole run.
    let steps = rows
        .windows(2)
        .map(|w| (w[1].1 - w[0].1).abs() / (w[1].0 - w[0].0) as f64);
    let largest = steps.fold(0.0, f64::max);
    assert!(
        largest < 0.4386e-3,
        "largest reference step {largest:e} rad per period"
    );
    // Stopped: from the abort on the reference decelerates to rest and stays there.
    let k = rows
        .iter()
        .position(|r| r.0 >= aborted_at)
        .expect("abort recorded");
    let rest = rows[rows.len() - 150].1;
    assert!(
        rows[rows.len() - 150..rows.len() - 100]
            .iter()
            .all(|r| (r.1 - rest).abs() < 1e-9)
    );
    // Held on at the last setpoint's velocity (toward 0) until the timeout, then braked:
    // at rest past where the abort found it, not far.
    assert!(
        rest < rows[k].1 && rest > -0.01,
        "at the abort {}, at rest {rest}",
        rows[k].1
    );
}

#[test]
fn a_fault_ends_the_session_not_the_service_and_reset_then_enable_open_a_new_one() {
    let s = serve("reset", "faraman-at2", &[]);
    // TDCGE: the shoulder, holding the arm's weight, has a gradient estimate (once the
    // loop has run a while: it starts from zero).
    let eps = (0..100).find_map(|_| {
        let v = s.status();
        if v["cycle"].as_u64().unwrap_or(0) > 300 {
            return v["joints"][1]["eps_hat"].as_f64();
        }
        std::thread::sleep(Duration::from_millis(50));
        None
    });
    let eps = eps.expect("the loop ran 300 cycles");
    assert!(eps != 0.0, "TDCGE's estimate on the shoulder");
    // A following-error bound no holding arm meets: the next cycle trips it, the
    // controlled stop escalates, the session ends faulted.
    let (code, out, err) = s.tdcctl(&["set", "controller.joint.1.following_error_max=1e-7"]);
    assert_eq!(code, Some(0), "{out}{err}");
    let faulted = (0..100).find_map(|_| {
        std::thread::sleep(Duration::from_millis(50));
        let v = s.status();
        (v["state"] == "faulted").then_some(v)
    });
    let faulted = faulted.expect("the controller reports faulted");
    let latched = faulted["latched"].as_str().expect("latched cause");
    assert!(latched.contains("following_error_max"), "{faulted}");
    // Nothing moves without a session; enable wants the fault reset first.
    let (code, _, err) = s.tdcctl(&["move", "--to", "0,0.8,3.14", "--duration-s", "1"]);
    assert_eq!(code, Some(4), "{err}");
    assert!(err.contains("runs no session"), "{err}");
    let (code, _, err) = s.tdcctl(&["enable"]);
    assert_eq!(code, Some(1));
    assert!(err.contains("reset the latched fault first"), "{err}");
    // Parameters are taken between sessions, and kept by the next one.
    let (code, _, err) = s.tdcctl(&["set", "controller.joint.1.following_error_max=0.05"]);
    assert_eq!(code, Some(0), "{err}");
    let (code, _, err) = s.tdcctl(&["set", "controller.law=tdc"]);
    assert_eq!(code, Some(0), "{err}");
    let (code, out, err) = s.tdcctl(&["reset"]);
    assert_eq!(code, Some(0), "{err}");
    assert!(out.starts_with("reset: disabled"), "{out}");
    let (code, _, err) = s.tdcctl(&["reset"]);
    assert_eq!(code, Some(1), "a second reset has nothing to reset");
    assert!(err.contains("nothing to reset"), "{err}");
    let (code, out, err) = s.tdcctl(&["enable"]);
    assert_eq!(code, Some(0), "{out}{err}");
    assert!(out.starts_with("enabled: a new session"), "{out}");
    let enabled = (0..100).any(|_| {
        std::thread::sleep(Duration::from_millis(50));
        s.status()["state"] == "enabled"
    });
    assert!(enabled, "the new session runs");
    // The new session's loop runs TDC: no gradient estimate on any joint.
    let joints = s.status()["joints"].clone();
    let eps: Vec<f64> = (0..3)
        .map(|i| joints[i]["eps_hat"].as_f64().expect("eps"))
        .collect();
    assert_eq!(eps, [0.0; 3], "the law set between sessions runs");
    let (code, out, err) = s.tdcctl(&["get", "controller.joint.1.following_error_max"]);
    assert_eq!(code, Some(0), "{err}");
    assert!(out.starts_with("0.05 "), "{out}");
    let (code, out, err) = s.tdcctl(&["move", "--to", "0,0.8,3.14", "--duration-s", "1"]);
    assert_eq!(code, Some(0), "{out}{err}");
    assert_eq!(result(&out).0, "succeeded", "{out}");
    let text = s.finish_text();
    let marks: Vec<&str> = text
        .lines()
        .filter(|l| l.starts_with('#'))
        .filter_map(|l| l.split(": ").nth(1).or(Some(l)))
        .collect();
    assert!(text.contains("faulted -> disabled: reset"), "{marks:?}");
    assert_eq!(
        text.matches("disabled -> enabling: enable").count(),
        2,
        "two sessions: {marks:?}"
    );
    assert!(
        text.contains("# set cycle=") && text.contains("(was 1e-7)"),
        "{marks:?}"
    );
}

#[test]
fn a_trajectory_longer_than_one_message_arrives_in_parts_and_succeeds() {
    let s = serve("parts", "faraman-at2", &[]);
    // 40 waypoints (three messages of at most 16): the waist out and back over 4 s.
    let mut csv = String::from("t_s,waist,shoulder,elbow\n");
    for k in 1..=40 {
        let t = 0.1 * k as f64;
        let waist = 0.04 * (std::f64::consts::PI * t / 4.0).sin().powi(2);
        csv += &format!("{t},{waist},0.7853981633974483,3.141592653589793\n");
    }
    let file = tmp("parts.csv");
    std::fs::write(&file, csv).expect("file");
    let (code, out, err) = s.tdcctl(&["trajectory", file.to_str().expect("path")]);
    assert_eq!(code, Some(0), "{out}{err}");
    assert!(out.starts_with("accepted at cycle"), "{out}");
    let (word, done) = result(&out);
    assert_eq!(word, "succeeded", "{out}");
    let accepted: u64 = out
        .split("accepted at cycle ")
        .nth(1)
        .and_then(|c| c.split_whitespace().next())
        .and_then(|c| c.parse().ok())
        .expect("accepted cycle");
    // It ran the whole 4 s (all 40 waypoints, not the first message's 1.6 s).
    assert!(done - accepted >= 3990, "{accepted} .. {done}");
    let rows = s.finish(0);
    let peak = rows
        .iter()
        .filter(|r| r.0 >= accepted && r.0 <= done)
        .map(|r| r.1)
        .fold(0.0, f64::max);
    assert!(
        (peak - 0.04).abs() < 1e-3,
        "the middle waypoints were followed: peak {peak}"
    );
}

#[test]
fn after_the_emergency_stop_a_serving_controller_refuses_reset_and_enable() {
    let s = serve("estop", "faraman-at2", &[]);
    let (code, _, err) = s.tdcctl(&["estop"]);
    assert_eq!(code, Some(0), "{err}");
    let faulted = (0..100).any(|_| {
        std::thread::sleep(Duration::from_millis(50));
        s.status()["state"] == "faulted"
    });
    assert!(faulted, "the e-stop ends the session");
    for what in ["reset", "enable"] {
        let (code, _, err) = s.tdcctl(&[what]);
        assert_eq!(code, Some(1), "{what}: {err}");
        assert!(err.contains("emergency stop has latched"), "{what}: {err}");
    }
    // Ctrl-C then ends the process with the session's ending: the e-stop's fault.
    s.ctl.signal(bins::SIGINT);
    let (status, _, log) = s.ctl.finish();
    assert_eq!(status.code(), Some(2), "{log}");
    assert_eq!(
        shm_files(&IpcConfig::new(&s.prefix).file_prefix()),
        Vec::<String>::new()
    );
}

#[test]
fn the_foxglove_bridge_serves_live_state_to_a_websocket_client() {
    use tungstenite::Message;
    use tungstenite::client::IntoClientRequest as _;
    let s = serve("foxglove", "faraman-at2", &[]);
    let mut bridge = Running::spawn(
        bins::tdcctl()
            .args(["--service-prefix", &s.prefix, "foxglove", "--port", "0"])
            .args(["--rate-hz", "50"]),
    );
    let line = bridge.wait_for_line("serving", PATIENCE);
    let url = line
        .split_whitespace()
        .find(|w| w.starts_with("ws://"))
        .unwrap_or_else(|| panic!("no address in {line:?}"))
        .to_owned();
    let mut request = url.as_str().into_client_request().expect("request");
    request.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        "foxglove.sdk.v1".parse().expect("header"),
    );
    let (mut ws, _) = tungstenite::connect(request).expect("connect");
    // The server's info, then its channels: find /tdc/state and subscribe.
    let channel = loop {
        if let Message::Text(t) = ws.read().expect("read") {
            let v: serde_json::Value = serde_json::from_str(&t).expect("JSON");
            if v["op"] == "advertise" {
                let c = v["channels"]
                    .as_array()
                    .and_then(|cs| cs.iter().find(|c| c["topic"] == "/tdc/state"))
                    .expect("/tdc/state advertised")
                    .clone();
                assert_eq!(c["encoding"], "json");
                assert_eq!(c["schemaName"], "tdc.State");
                break c["id"].as_u64().expect("channel id");
            }
        }
    };
    let subscribe = serde_json::json!({"op": "subscribe",
        "subscriptions": [{"id": 7, "channelId": channel}]});
    ws.send(Message::Text(subscribe.to_string().into()))
        .expect("subscribe");
    // Binary message data: opcode 1, subscription id, log time, the JSON sample.
    let mut cycles = Vec::new();
    while cycles.len() < 20 {
        if let Message::Binary(b) = ws.read().expect("read") {
            assert_eq!(b[0], 1, "message data");
            assert_eq!(u32::from_le_bytes(b[1..5].try_into().expect("id")), 7);
            let v: serde_json::Value = serde_json::from_slice(&b[13..]).expect("JSON");
            assert_eq!(v["state"], "enabled", "{v}");
            assert_eq!(v["joints"].as_array().map(Vec::len), Some(3));
            assert_eq!(v["joints"][1]["name"], "shoulder");
            cycles.push(v["cycle"].as_u64().expect("cycle"));
        }
    }
    assert!(cycles.windows(2).all(|w| w[1] > w[0]), "live: {cycles:?}");
    let _ = ws.close(None);
    bridge.signal(bins::SIGINT);
    let (status, _, log) = bridge.finish();
    assert_eq!(status.code(), Some(0), "{log}");
    let _ = s.finish(0);
}

#[test]
fn an_enable_no_drive_answers_leaves_the_service_up_and_a_later_one_opens_a_session() {
    // The drive is a process of its own here: killed (-9), the session ends; an enable
    // with no drive to answer is refused with why, and the service stays up, faulted,
    // answering status; once a drive serves again, reset and enable open a session.
    let prefix = unique_prefix("serve-no-drive");
    let plant = || {
        let mut p = Running::spawn(bins::plant_sim().args([
            "--preset",
            "faraman-at2",
            "--service-prefix",
            &prefix,
            "--mode",
            "realtime",
            "--watchdog-ms",
            "2000",
        ]));
        p.wait_for_line("serving", PATIENCE);
        p
    };
    let first = plant();
    let record = tmp("serve-no-drive.csv");
    let mut ctl = Running::spawn(
        bins::controller()
            .args([
                "--preset",
                "faraman-at2",
                "--serve",
                "--backend",
                "iceoryx2",
            ])
            .args(["--service-prefix", &prefix, "--mode", "realtime"])
            .args(["--startup-timeout-s", "1"])
            .args(["--set", "runtime.allow_degraded=true"])
            .args(["--set", "runtime.feedback_deadline_ms=1000"])
            .args(["--set", "runtime.watchdog_ms=2000"])
            .arg("--record")
            .arg(&record),
    );
    ctl.wait_for_line("serving: holding position", PATIENCE);
    let s = Serving {
        ctl,
        prefix: prefix.clone(),
        record,
    };
    first.signal(9);
    let _ = first.finish();
    let state = |want: &str| {
        (0..200).find_map(|_| {
            let (code, out, _) = s.tdcctl(&["--json", "status"]);
            let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap_or_default();
            if code == Some(0) && v["state"] == want {
                return Some(v);
            }
            std::thread::sleep(Duration::from_millis(50));
            None
        })
    };
    let faulted = state("faulted").expect("the session ends faulted");
    assert!(
        faulted["latched"].as_str().unwrap_or("").contains("drive"),
        "{faulted}"
    );
    let (code, _, err) = s.tdcctl(&["reset"]);
    assert_eq!(code, Some(0), "{err}");
    let (code, out, err) = s.tdcctl(&["enable"]);
    assert_eq!(code, Some(1), "no drive answers: {out}{err}");
    assert!(err.starts_with("refused: "), "{err}");
    // Still up: faulted with the enable's failure latched, taking sets.
    let v = state("faulted").expect("the service answers");
    assert!(
        v["latched"]
            .as_str()
            .unwrap_or("")
            .contains("an enable could not open a new session"),
        "{v}"
    );
    // A second try with still no drive: refused again, faulted again (a reset first).
    let (code, _, err) = s.tdcctl(&["reset"]);
    assert_eq!(code, Some(0), "{err}");
    let (code, out, err) = s.tdcctl(&["enable"]);
    assert_eq!(code, Some(1), "{out}{err}");
    let v = state("faulted").expect("faulted again");
    assert!(
        v["latched"]
            .as_str()
            .unwrap_or("")
            .contains("an enable could not"),
        "{v}"
    );
    let (code, _, err) = s.tdcctl(&["set", "controller.law=tdc"]);
    assert_eq!(code, Some(0), "{err}");
    let second = plant();
    for what in ["reset", "enable"] {
        let (code, out, err) = s.tdcctl(&[what]);
        assert_eq!(code, Some(0), "{what}: {out}{err}");
    }
    assert!(state("enabled").is_some(), "the new session runs");
    let (code, out, err) = s.tdcctl(&["move", "--to", "0,0.8,3.14", "--duration-s", "1"]);
    assert_eq!(code, Some(0), "{out}{err}");
    assert_eq!(result(&out).0, "succeeded", "{out}");
    s.ctl.signal(bins::SIGINT);
    let (status, _, log) = s.ctl.finish();
    assert_eq!(status.code(), Some(130), "{log}");
    second.signal(bins::SIGINT);
    let _ = second.finish();
    let text = std::fs::read_to_string(&s.record).expect("recording");
    assert!(
        text.contains("an enable could not open a new session"),
        "the recording marks the refused enable"
    );
    // Nothing left, not even of the drive killed with -9 (its files are cleaned up as
    // a dead node's by the processes after it).
    assert_eq!(
        shm_files(&IpcConfig::new(&prefix).file_prefix()),
        Vec::<String>::new()
    );
}

/// `tdcctl soak ARGS` into `out` through `controller`: its exit code, report and stderr.
fn soak(
    args: &[&str],
    out: &std::path::Path,
    controller: &std::path::Path,
) -> (Option<i32>, serde_json::Value, String) {
    let _ = std::fs::remove_dir_all(out);
    let o = bins::tdcctl()
        .args(["--service-prefix", &unique_prefix("soak")])
        .arg("soak")
        .args(args)
        .arg("--out")
        .arg(out)
        .arg("--controller")
        .arg(controller)
        .output()
        .expect("tdcctl soak");
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    let report = std::fs::read_to_string(out.join("report.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    (o.status.code(), report, err)
}

#[test]
fn a_soak_of_every_preset_meets_each_injected_fault_and_a_broken_controller_fails_it() {
    // Every preset for 10 simulated minutes, 4 faults each.
    let out = tmp("soak");
    let every = [
        "--preset",
        "pendulum",
        "--preset",
        "jtm10",
        "--preset",
        "faraman-at2",
        "--minutes",
        "10",
        "--faults",
        "4",
    ];
    let (code, report, err) = soak(&every, &out, &bins::bin("controller"));
    assert_eq!(code, Some(0), "{err}");
    let runs = report["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 3);
    for r in runs {
        let name = r["preset"].as_str().expect("preset");
        assert!(
            r["failures"].as_array().is_some_and(Vec::is_empty),
            "{name}: {r}"
        );
        assert!(r["simulated_s"].as_f64() >= Some(600.0), "{name}");
        // Two of the four faults end a session (encoder jump, device error), each met
        // within the bound; the soak reset and enabled after each.
        let faults = r["faults"].as_array().expect("faults");
        assert_eq!(faults.len(), 4);
        for f in faults {
            let at = (f["at_s"].as_f64().expect("at") * 1000.0).round() as i64;
            match f["ends_with"].as_str() {
                Some(_) => {
                    let met = f["met_at_cycle"].as_i64().expect("met");
                    assert!((met - at).abs() <= 2, "{name}: {f}");
                }
                None => assert!(f["met_at_cycle"].is_null(), "{name}: {f}"),
            }
        }
        assert_eq!(r["sessions"], 3, "{name}");
        assert_eq!(r["summary"]["service"]["sessions"], 3, "{name}");
        assert!(r["law_switches"].as_u64() >= Some(3), "{name}");
        assert!(r["refused_as_expected"].as_u64() >= Some(1), "{name}");
        let t = r["trajectories"].as_u64().expect("trajectories");
        // Every trajectory but the ones a fault ended succeeded.
        assert!(
            r["succeeded"].as_u64().expect("succeeded") + 2 >= t,
            "{name}: {r}"
        );
        assert!(r["stream"]["samples"].as_u64() > Some(1000), "{name}");
        assert_eq!(r["stream"]["out_of_order"], 0, "{name}");
        assert!(
            r["memory"].as_array().is_some_and(|m| m.len() > 8),
            "{name}"
        );
        let svg = std::fs::read_to_string(out.join(format!("errors-{name}.svg"))).expect("svg");
        assert!(
            svg.starts_with("<svg") && svg.contains("polyline"),
            "{name}"
        );
    }
    let md = std::fs::read_to_string(out.join("report.md")).expect("report.md");
    assert!(md.contains("Result: **PASS**"), "{md}");
    // A soak through a controller whose path tolerance no motion meets: the
    // trajectories abort and the soak says so.
    let wrapper = tmp("tight-controller.sh");
    std::fs::write(
        &wrapper,
        format!(
            "#!/bin/sh\nexec {} \"$@\" --set controller.joint.0.path_tolerance=1e-9\n",
            bins::bin("controller").display()
        ),
    )
    .expect("wrapper");
    std::process::Command::new("chmod")
        .args(["+x", wrapper.to_str().expect("path")])
        .status()
        .expect("chmod");
    let short = ["--preset", "pendulum", "--minutes", "1", "--faults", "0"];
    let (code, report, err) = soak(&short, &tmp("soak-tight"), &wrapper);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("FAIL: pendulum: trajectory"), "{err}");
    assert!(err.contains("aborted"), "{err}");
    assert!(
        !report["runs"][0]["failures"]
            .as_array()
            .expect("failures")
            .is_empty()
    );
}

#[test]
fn a_replay_of_a_served_recording_gives_its_commands_bit_for_bit_and_a_retune_differs() {
    // A real-time serving run recorded to MCAP: two moves, the law and a gain set
    // online between them, a session ended by a fault and a new one enabled. The drive
    // takes 20 ms to enable in each session (the law restarts from rest at each of
    // those periods). The replay from the recording alone (its preset, its inputs, its
    // online sets) gives every recorded command exactly; with a gain overridden,
    // different ones.
    let s = serve_into(
        "replay",
        "faraman-at2",
        &["plant.enable_delay_s=0.02"],
        "mcap",
    );
    let go = |to: &str| {
        // Goals are refused while the drive is still enabling.
        let enabled = (0..100).any(|_| {
            let on = s.status()["state"] == "enabled";
            if !on {
                std::thread::sleep(Duration::from_millis(20));
            }
            on
        });
        assert!(enabled, "{}", s.status());
        let (code, out, err) = s.tdcctl(&["move", "--to", to, "--duration-s", "1"]);
        assert_eq!(code, Some(0), "{out}{err}");
        assert_eq!(result(&out).0, "succeeded", "{out}");
    };
    go("0.02,0.8,3.12");
    for set in [
        "controller.law=tdc",
        "controller.joint.1.natural_frequency_rad_s=12",
    ] {
        let (code, _, err) = s.tdcctl(&["set", set]);
        assert_eq!(code, Some(0), "{err}");
    }
    go("0,0.7853981633974483,3.141592653589793");
    let (code, _, err) = s.tdcctl(&["set", "controller.joint.1.following_error_max=1e-7"]);
    assert_eq!(code, Some(0), "{err}");
    let faulted = (0..100).any(|_| {
        std::thread::sleep(Duration::from_millis(50));
        s.status()["state"] == "faulted"
    });
    assert!(faulted);
    for cmd in [
        &["set", "controller.joint.1.following_error_max=0.05"][..],
        &["set", "controller.law=tdcge"][..],
        &["reset"][..],
        &["enable"][..],
    ] {
        let (code, out, err) = s.tdcctl(cmd);
        assert_eq!(code, Some(0), "{cmd:?}: {out}{err}");
    }
    go("0.02,0.8,3.12");
    let record = s.finish_file();
    let replay = |extra: &[&str]| {
        let out = bins::tdcctl()
            .arg("replay")
            .arg(&record)
            .args(extra)
            .output()
            .expect("tdcctl replay");
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).into_owned()
                + &String::from_utf8_lossy(&out.stderr),
        )
    };
    let (code, said) = replay(&[]);
    assert_eq!(code, Some(0), "{said}");
    let count = |what: &str| -> (u64, u64) {
        let line = said
            .lines()
            .find(|l| l.contains(what))
            .unwrap_or_else(|| panic!("{what}: {said}"));
        let n: Vec<u64> = line
            .split_whitespace()
            .filter_map(|w| w.parse().ok())
            .collect();
        (n[0], n[1])
    };
    let (same, cycles) = count("commands identical");
    assert!(cycles > 2000, "{said}");
    assert_eq!(same, cycles, "every command, bit for bit: {said}");
    let (agree, decoded) = count("positions decoded");
    assert_eq!(agree, decoded, "{said}");
    assert!(said.contains(", 2 sessions, "), "{said}");
    assert!(said.contains("online sets"), "{said}");
    // Re-tuned: the shoulder's K_GE raised.
    let (code, said) = replay(&["--set", "controller.joint.1.k_ge_per_s=200"]);
    assert_eq!(code, Some(0), "{said}");
    let (same, _) = {
        let line = said
            .lines()
            .find(|l| l.contains("commands identical"))
            .expect("line");
        let n: Vec<u64> = line
            .split_whitespace()
            .filter_map(|w| w.parse().ok())
            .collect();
        (n[0], n[1])
    };
    assert!(same < cycles / 2, "{said}");
    let shoulder = said
        .lines()
        .find(|l| l.starts_with("shoulder:"))
        .expect("shoulder");
    assert!(!shoulder.contains("max |Δu| 0.000000e0"), "{shoulder}");
    // A bad override is refused by name.
    let (code, said) = replay(&["--set", "controller.joint.1.k_ge_per_s=-3"]);
    assert_ne!(code, Some(0));
    assert!(said.contains("k_ge_per_s") && said.contains("-3"), "{said}");
    // Cut as a crash cuts it (mid-chunk, no summary, no end magic): replayed to its last
    // whole chunk, bit for bit, and the output says so.
    let bytes = std::fs::read(&record).expect("recording");
    let cut_file = tmp("replay-cut.mcap");
    std::fs::write(&cut_file, &bytes[..bytes.len() * 3 / 5 + 7]).expect("cut copy");
    let out = bins::tdcctl()
        .arg("replay")
        .arg(&cut_file)
        .output()
        .expect("tdcctl replay");
    let said =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{said}");
    assert!(
        said.contains("replayed up to its last whole chunk"),
        "{said}"
    );
    let line = said
        .lines()
        .find(|l| l.contains("commands identical"))
        .expect("line");
    let n: Vec<u64> = line
        .split_whitespace()
        .filter_map(|w| w.parse().ok())
        .collect();
    assert!(n[1] > 0 && n[1] < cycles, "{said}");
    assert_eq!(n[0], n[1], "{said}");
}

/// Part `part` of `parts` of goal `goal`: the waist to `to` and back to 0 over the
/// second from `t0_s`.
fn goal_part(goal: u64, part: u32, parts: u32, t0_s: f64, to: f64) -> api::GoalRequest {
    let mut r = api::GoalRequest::new(api::GoalRequest::FOLLOW, goal, 3);
    (r.part, r.parts, r.count) = (part, parts, 2);
    for (k, (dt, waist)) in [(0.5, to), (1.0, 0.0)].into_iter().enumerate() {
        r.waypoints[k].t_s = t0_s + dt;
        r.waypoints[k].pos[..3].copy_from_slice(&[
            waist,
            std::f64::consts::FRAC_PI_4,
            std::f64::consts::PI,
        ]);
    }
    r
}

#[test]
fn a_trajectory_in_parts_runs_only_whole_and_a_late_twice_or_stray_part_aborts_it() {
    let s = serve("atomic", "faraman-at2", &[]);
    let client =
        api::ipc::command::CommandClient::open(&IpcConfig::new(&s.prefix)).expect("command client");
    let answer = |r: &api::GoalRequest| {
        let pending = client.send(r).expect("send");
        pending
            .next(Duration::from_secs(5))
            .expect("receive")
            .expect("an answer within 5 s")
    };
    let aborted = |r: &api::GoalRequest, why: &str| {
        let a = answer(r);
        assert_eq!(
            (a.goal, a.result_name()),
            (r.goal, "aborted"),
            "{}",
            a.reason()
        );
        assert!(a.reason().contains(why), "{:?} lacks {why:?}", a.reason());
    };
    // A paused client: its second part comes 10.5 s after its first.
    assert_eq!(answer(&goal_part(1, 0, 2, 0.0, 0.03)).result_name(), "part");
    std::thread::sleep(Duration::from_millis(10_500));
    let late = "goal 1 aborted: part 2 of 2 did not come within 10 s";
    aborted(&goal_part(1, 1, 2, 1.0, 0.03), late);
    // Twice, then the rest of that goal: each part told the same abort.
    assert_eq!(answer(&goal_part(2, 0, 3, 0.0, 0.03)).result_name(), "part");
    aborted(
        &goal_part(2, 0, 3, 0.0, 0.03),
        "goal 2 aborted: part 1 of 3 came twice",
    );
    aborted(&goal_part(2, 1, 3, 1.0, 0.03), "came twice");
    aborted(&goal_part(2, 2, 3, 2.0, 0.03), "came twice");
    // Out of order, a first part missing, a count that changes.
    assert_eq!(answer(&goal_part(3, 0, 3, 0.0, 0.03)).result_name(), "part");
    aborted(
        &goal_part(3, 2, 3, 2.0, 0.03),
        "part 3 of 3 came before part 2",
    );
    aborted(&goal_part(4, 1, 2, 1.0, 0.03), "part 2 of 2 came first");
    assert_eq!(answer(&goal_part(5, 0, 3, 0.0, 0.03)).result_name(), "part");
    aborted(
        &goal_part(5, 1, 2, 1.0, 0.03),
        "part 2 says 2 parts, part 1 said 3",
    );
    assert_eq!(s.status()["goals_open"], 0);
    // Nothing of those moved the arm; a whole one does, and succeeds.
    assert_eq!(answer(&goal_part(6, 0, 2, 0.0, 0.02)).result_name(), "part");
    let pending = client.send(&goal_part(6, 1, 2, 1.0, 0.02)).expect("send");
    let accepted = pending
        .next(Duration::from_secs(5))
        .expect("receive")
        .expect("accepted");
    assert_eq!(accepted.result_name(), "accepted", "{}", accepted.reason());
    let done = pending
        .next(Duration::from_secs(30))
        .expect("receive")
        .expect("its end");
    assert_eq!(done.result_name(), "succeeded", "{}", done.reason());
    assert!(done.cycle - accepted.cycle >= 1990, "{accepted:?} {done:?}");
    // The client's node and its ports, gone before the check that nothing is left.
    drop(pending);
    drop(client);
    let rows = s.finish(0);
    let before: Vec<f64> = rows
        .iter()
        .filter(|r| r.0 < accepted.cycle)
        .map(|r| r.1)
        .collect();
    let spread = before.iter().copied().fold(f64::MIN, f64::max)
        - before.iter().copied().fold(f64::MAX, f64::min);
    assert!(
        before.len() > 10_000 && spread < 1e-9,
        "the waist held until goal 6: {} rows, spread {spread}",
        before.len()
    );
    let peak = rows
        .iter()
        .filter(|r| r.0 >= accepted.cycle && r.0 <= done.cycle)
        .map(|r| r.1)
        .fold(0.0, f64::max);
    assert!((peak - 0.02).abs() < 1e-3, "goal 6 ran whole: peak {peak}");
}

#[test]
fn with_every_monitor_place_held_status_move_and_trajectory_still_work() {
    // Eight idle watchers hold every monitor place of the state stream.
    let s = serve("monitors-held", "faraman-at2", &[]);
    let config = IpcConfig::new(&s.prefix);
    let held: Vec<StateMonitor> = (0..MAX_MONITORS)
        .map(|_| StateMonitor::open(&config).expect("a monitor"))
        .collect();
    assert!(StateMonitor::open(&config).is_err(), "every place is held");
    let (code, out, err) = s.tdcctl(&["status"]);
    assert_eq!(code, Some(0), "{out}{err}");
    assert!(out.contains("every state monitor place is held"), "{out}");
    let to = "0.01,0.7853981633974483,3.141592653589793";
    let (code, out, err) = s.tdcctl(&["move", "--to", to, "--duration-s", "0.5"]);
    assert_eq!(code, Some(0), "{out}{err}");
    assert_eq!(result(&out).0, "succeeded", "{out}");
    let file = tmp("monitors-held.csv");
    std::fs::write(
        &file,
        "t_s,waist,shoulder,elbow\n0.5,0,0.7853981633974483,3.141592653589793\n",
    )
    .expect("file");
    let (code, out, err) = s.tdcctl(&["trajectory", file.to_str().expect("path")]);
    assert_eq!(code, Some(0), "{out}{err}");
    assert_eq!(result(&out).0, "succeeded", "{out}");
    drop(held);
    s.finish_text();
}

/// The files of `prefix` in /dev/shm and iceoryx2's root that any user may write.
fn world_writable(prefix: &str) -> Vec<PathBuf> {
    use std::os::unix::fs::PermissionsExt as _;
    shm_files(&IpcConfig::new(prefix).file_prefix())
        .into_iter()
        .map(PathBuf::from)
        .filter(|p| {
            std::fs::metadata(p).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o002 != 0)
        })
        .collect()
}

#[test]
fn with_every_world_writable_file_of_the_prefix_overwritten_the_drive_still_goes_safe() {
    use std::io::Write as _;
    let s = serve("tampered", "pendulum", &[]);
    // As another local user can: 16 bytes over the start of every file of the prefix
    // that others may write (the node counter among them), so that no new iceoryx2
    // node can be made on it.
    let tampered = world_writable(&s.prefix);
    for path in &tampered {
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .open(path)
            .expect("open for writing");
        f.write_all(&[0xff; 16]).expect("overwrite");
    }
    assert!(
        !tampered.is_empty(),
        "the prefix has no world-writable file to tamper with"
    );
    let (code, _, err) = s.tdcctl(&["estop"]);
    assert_eq!(code, Some(0), "{} files overwritten: {err}", tampered.len());
    // The controller goes to the safe output either way: by the e-stop (a fault,
    // exit 2), or, when it meets the tampered counter first (its own next node), by
    // ending with the drive disabled (an error, exit 1). It never runs on.
    s.ctl.signal(bins::SIGINT);
    let (status, _, log) = s.ctl.finish();
    assert!(matches!(status.code(), Some(1 | 2)), "{log}");
    assert!(
        log.contains("emergency stop") || log.contains("node counter"),
        "{log}"
    );
    assert!(
        log.contains("lifecycle: shutdown"),
        "the drive was not shut down: {log}"
    );
    // What the tampering left of the prefix.
    for f in shm_files(&IpcConfig::new(&s.prefix).file_prefix()) {
        let _ = std::fs::remove_file(f);
    }
}

#[test]
fn with_four_command_clients_stuck_and_eight_monitors_open_stop_and_estop_act() {
    let s = serve("stuck", "pendulum", &[]);
    let mut stuck = Vec::new();
    for k in 0..4 {
        let c = Running::spawn(
            bins::tdcctl()
                .args(["--service-prefix", &s.prefix, "move", "--to"])
                .arg(format!("{}", 0.01 * f64::from(k + 1)))
                .args(["--duration-s", "60"]),
        );
        // Its goal sent and answered (the answer is on its stdout, unread here); then
        // stopped mid-request: it holds its client place and reads nothing more.
        std::thread::sleep(Duration::from_secs(2));
        c.signal(bins::SIGSTOP);
        stuck.push(c);
    }
    let mut monitors = Vec::new();
    for _ in 0..MAX_MONITORS {
        monitors.push(Running::spawn(
            bins::tdcctl()
                .args([
                    "--service-prefix",
                    &s.prefix,
                    "watch",
                    "--interval-ms",
                    "500",
                ])
                .args(["--idle-s", "60"]),
        ));
    }
    std::thread::sleep(Duration::from_secs(1));
    let (code, _, err) = s.tdcctl(&["estop"]);
    assert_eq!(code, Some(0), "estop: {err}");
    let (code, _, err) = s.tdcctl(&["stop"]);
    assert_eq!(code, Some(0), "stop: {err}");
    for c in stuck.into_iter().chain(monitors) {
        c.signal(bins::SIGKILL);
        c.signal(bins::SIGCONT);
        let _ = c.finish();
    }
    // The e-stop latched first: whether the stop came over the goal service (the
    // controller holds, faulted) or the operator's socket (it ends), the ending is
    // the e-stop's fault.
    s.ctl.signal(bins::SIGINT);
    let (status, _, log) = s.ctl.finish();
    assert_eq!(status.code(), Some(2), "{log}");
    assert!(log.contains("emergency stop"), "{log}");
    assert_eq!(
        shm_files(&IpcConfig::new(&s.prefix).file_prefix()),
        Vec::<String>::new()
    );
}
