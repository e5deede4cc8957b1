//! The checks that need a reader nobody here wrote, run by the README's test command:
//! a real-time run killed with SIGKILL keeps all but its last 100 ms, read back by the
//! `mcap` Python package (`tests/py/check_mcap_crash.py`), and the Python client on the
//! `iceoryx2` package against the real processes (`clients/python/check.sh`).
//!
//! They need a Python with `mcap`, `lz4`, `zstandard` and `iceoryx2==0.10.0`: the one
//! named by `TDC_TEST_PYTHON`, or the venv `.ci/run` makes at `target/ci-venv`. Without
//! one, each test says so and passes without checking (the binaries' own tests still run).

use std::path::{Path, PathBuf};
use std::process::Command;

use tdc_tests::bins;

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The Python to check with, if one with every package is there.
fn python() -> Option<PathBuf> {
    let python = match std::env::var_os("TDC_TEST_PYTHON") {
        Some(p) => PathBuf::from(p),
        None => workspace().join("target/ci-venv/bin/python"),
    };
    if !python.exists() {
        eprintln!(
            "skipped: no Python venv at {} (set TDC_TEST_PYTHON, or run .ci/run, which makes it)",
            python.display()
        );
        return None;
    }
    let probe = Command::new(&python)
        .args(["-c", "import mcap, lz4, zstandard, iceoryx2"])
        .output()
        .expect("run python");
    if !probe.status.success() {
        eprintln!(
            "skipped: {} lacks a package ({})",
            python.display(),
            String::from_utf8_lossy(&probe.stderr).trim()
        );
        return None;
    }
    Some(python)
}

fn run(mut command: Command) {
    let output = command.output().expect("run the check");
    let out = String::from_utf8_lossy(&output.stdout);
    let err = String::from_utf8_lossy(&output.stderr);
    eprintln!("{out}");
    assert!(output.status.success(), "{}: {out}\n{err}", output.status);
}

#[test]
fn a_killed_runs_mcap_recording_reads_back_with_the_mcap_package() {
    let Some(python) = python() else { return };
    let work = tempdir("mcap-crash");
    let mut c = Command::new(python);
    c.arg(workspace().join("tests/py/check_mcap_crash.py"))
        .arg(bins::bin("controller"))
        .arg(&work);
    run(c);
    let _ = std::fs::remove_dir_all(&work);
}

#[test]
fn the_python_client_moves_the_arm_and_leaves_nothing_behind() {
    let Some(python) = python() else { return };
    let bin_dir = bins::bin("controller")
        .parent()
        .expect("bin dir")
        .to_path_buf();
    let mut c = Command::new("bash");
    c.arg(workspace().join("clients/python/check.sh"))
        .arg(python)
        .arg(bin_dir);
    run(c);
}

fn tempdir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tdc-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}
