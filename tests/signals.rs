//! The long `tdcctl` commands stop on the first Ctrl-C (SIGINT) with their outputs
//! whole, also when started by a shell that ignores SIGINT for its background jobs;
//! a closed stdout ends `tdcctl watch` quietly.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use tdc_tests::bins::{self, Running};
use tdc_tests::rig::{shm_files, unique_prefix};

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("tdc-signals-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    dir.join(name)
}

/// `tdcctl ARGS` as a non-interactive shell starts a background job: SIGINT ignored.
fn tdcctl_ignoring_sigint(args: &[&str]) -> Command {
    let mut cmd = Command::new("sh");
    cmd.arg("-c")
        .arg("trap '' INT; exec \"$0\" \"$@\"")
        .arg(bins::bin("tdcctl"))
        .args(args)
        .env("NO_COLOR", "1");
    cmd
}

/// Waits (a bound against a hang, not a timing assertion) for `r` to end.
fn ended(r: Running, within: Duration) -> (Option<i32>, String) {
    let end = Instant::now() + within;
    while Instant::now() < end {
        // Ended: a zombie (not yet reaped) or gone.
        if std::fs::read_to_string(format!("/proc/{}/stat", r.pid()))
            .map_or(true, |s| s.contains(") Z "))
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let (status, _, err) = r.finish();
    (status.code(), err)
}

#[test]
fn a_sweep_stops_on_the_first_ctrl_c_with_the_points_done_as_a_valid_csv() {
    let out = tmp("sweep.csv");
    let _ = std::fs::remove_file(&out);
    let values: Vec<String> = (1..=500).map(|k| format!("{}", 20 + k)).collect();
    let grid = format!("controller.joint.0.k_ge_per_s={}", values.join(","));
    let mut cmd = tdcctl_ignoring_sigint(&[
        "sweep",
        "--preset",
        "pendulum",
        "--set",
        "controller.duration_s=10",
        "--grid",
        &grid,
        "--jobs",
        "2",
        "--out",
        out.to_str().expect("path"),
    ]);
    let r = Running::spawn(&mut cmd);
    std::thread::sleep(Duration::from_secs(4));
    r.signal(bins::SIGINT);
    let (code, err) = ended(r, Duration::from_secs(60));
    assert_eq!(code, Some(130), "{err}");
    let said = err
        .lines()
        .find(|l| l.contains("interrupted"))
        .unwrap_or_else(|| panic!("no interrupted line: {err}"));
    let done: usize = said
        .split("interrupted (Ctrl-C or SIGTERM): ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{said}"));
    assert!(done < 500, "{said}");
    let text = std::fs::read_to_string(&out).expect("the partial sweep");
    let mut lines = text.lines();
    assert!(lines.next().expect("meta").starts_with("# tdcctl sweep: "));
    let header = lines.next().expect("header");
    let width = header.split(',').count();
    let rows: Vec<&str> = lines.collect();
    // The pendulum has one joint: a row per point done.
    assert_eq!(rows.len(), done, "{said}\n{text}");
    for row in &rows {
        assert_eq!(row.split(',').count(), width, "{row}");
        assert!(row.ends_with(",completed"), "{row}");
    }
    // sweep-merge names what is missing.
    let merged = tmp("merged.csv");
    let m = bins::tdcctl()
        .args(["sweep-merge", "--out"])
        .arg(&merged)
        .arg(&out)
        .output()
        .expect("sweep-merge");
    let merr = String::from_utf8_lossy(&m.stderr);
    assert!(
        merr.contains(&format!("{} of 500 points missing", 500 - done)),
        "{merr}"
    );
}

#[test]
fn a_soak_stops_on_sigint_to_its_pid_and_reports_that_it_was_interrupted() {
    let out = tmp("soak");
    let _ = std::fs::remove_dir_all(&out);
    let prefix = unique_prefix("soak-int");
    let mut cmd = tdcctl_ignoring_sigint(&[
        "--service-prefix",
        &prefix,
        "soak",
        "--preset",
        "pendulum",
        "--minutes",
        "30",
        "--faults",
        "0",
        "--out",
        out.to_str().expect("path"),
        "--controller",
        bins::bin("controller").to_str().expect("path"),
    ]);
    cmd.args(["--every-s", "1"]);
    let mut r = Running::spawn(&mut cmd);
    // Its first progress line: the pair is up and driven.
    r.wait_for_line("", Duration::from_secs(60));
    std::thread::sleep(Duration::from_secs(2));
    // To its PID only (not its group): the soak itself must stop its pair.
    r.signal(bins::SIGINT);
    let (code, err) = ended(r, Duration::from_secs(90));
    assert_eq!(code, Some(130), "{err}");
    assert!(err.contains("INTERRUPTED"), "{err}");
    let md = std::fs::read_to_string(out.join("report.md")).expect("report.md");
    assert!(
        md.contains("Result: **INTERRUPTED (Ctrl-C or SIGTERM) after "),
        "{md}"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).expect("json"))
            .expect("report.json");
    assert_eq!(json["interrupted"], true);
    let ran = json["runs"][0]["simulated_s"]
        .as_f64()
        .expect("simulated_s");
    assert!(ran > 0.0 && ran < 1800.0, "{ran}");
    assert_eq!(shm_files(&format!("tdc_{prefix}-")), Vec::<String>::new());
}

#[test]
fn tdcctl_watch_into_a_closed_pipe_ends_quietly_with_exit_0() {
    // A served pendulum publishing its state.
    let prefix = unique_prefix("watch-pipe");
    let mut ctl = bins::controller();
    ctl.args(["--preset", "pendulum", "--serve", "--backend", "iceoryx2"])
        .args([
            "--spawn-plant",
            "--mode",
            "realtime",
            "--service-prefix",
            &prefix,
        ])
        .args(["--set", "runtime.allow_degraded=true"])
        .args(["--set", "runtime.watchdog_ms=2000"]);
    let mut ctl = Running::spawn(&mut ctl);
    ctl.wait_for_line("serving: holding position", Duration::from_secs(60));
    // `tdcctl watch | head -1`: the reader leaves after one line; watch's own status.
    let out = Command::new("bash")
        .arg("-c")
        .arg("\"$0\" --service-prefix \"$1\" watch | head -1; echo \"watch exit ${PIPESTATUS[0]}\"")
        .arg(bins::bin("tdcctl"))
        .arg(&prefix)
        .stdin(Stdio::null())
        .output()
        .expect("bash");
    let text = String::from_utf8_lossy(&out.stdout);
    let err = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 2, "{text}{err}");
    assert!(lines[0].starts_with("cycle "), "{text}");
    assert_eq!(lines[1], "watch exit 0", "{err}");
    assert!(!err.contains("panicked"), "{err}");
    ctl.signal(bins::SIGINT);
    let (status, _, log) = ctl.finish();
    assert_eq!(status.code(), Some(130), "{log}");
    assert_eq!(shm_files(&format!("tdc_{prefix}_")), Vec::<String>::new());
}
