//! The controller as a service other processes watch: its state stream and `tdcctl`,
//! with the real binaries.
//!
//! Build the binaries first (see `tdc_tests::bins`).

use std::path::PathBuf;
use std::time::Duration;

use hal::ipc::IpcConfig;
use hal::ipc::stream::{MAX_MONITORS, StateMonitor};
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
    assert_eq!(out.status.code(), Some(1));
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
    assert_eq!(out.status.code(), Some(1));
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
