//! The workspace's binaries as separate processes, for the two-process tests.
//!
//! The binaries belong to other packages, so cargo does not build them for these tests:
//! build them first in the same profile (the README's test command does:
//! `cargo build --release --workspace --bins && cargo nextest run --release --workspace`).

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

/// `target/<profile>/<name>`, found from this test executable
/// (`target/<profile>/deps/<test>-<hash>`).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable");
    let profile_dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("target/<profile>/deps");
    let path = profile_dir.join(name);
    assert!(
        path.is_file(),
        "{} is missing: build the binaries first, in the profile of the tests: \
         `cargo build --release --workspace --bins` (or without --release for a \
         debug test run)",
        path.display()
    );
    path
}

pub fn controller() -> Command {
    let mut c = Command::new(bin("controller"));
    c.env("RUST_LOG", "info").env("NO_COLOR", "1");
    c
}

pub fn tdcctl() -> Command {
    let mut c = Command::new(bin("tdcctl"));
    c.env("RUST_LOG", "info").env("NO_COLOR", "1");
    c
}

pub fn plant_sim() -> Command {
    let mut c = Command::new(bin("plant-sim"));
    c.env("RUST_LOG", "info").env("NO_COLOR", "1");
    c
}

/// The text without ANSI colour sequences (`ESC [ ... letter`).
pub fn plain(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for d in chars.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// Runs to completion; panics with both outputs if it fails.
pub fn run_ok(cmd: &mut Command) -> Output {
    let mut out = cmd.output().expect("spawn");
    out.stderr = plain(&String::from_utf8_lossy(&out.stderr)).into_bytes();
    assert!(
        out.status.success(),
        "{cmd:?} failed with {}\n--- stdout\n{}\n--- stderr\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs `cmd` (stdin and stdout closed) and returns its exit code and plain stderr;
/// panics, after a SIGKILL, if it has not ended within `secs` seconds (a process that
/// hangs, not a timing assertion).
pub fn output_within(cmd: &mut Command, secs: u64) -> (Option<i32>, String) {
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let end = Instant::now() + Duration::from_secs(secs);
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if Instant::now() >= end {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{cmd:?}: still running after {secs} s");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut err = String::new();
    if let Some(mut e) = child.stderr.take() {
        let _ = std::io::Read::read_to_string(&mut e, &mut err);
    }
    (status.code(), plain(&err))
}

/// A running process whose stderr is read line by line; killed if dropped running.
#[derive(Debug)]
pub struct Running {
    child: Option<Child>,
    lines: Receiver<String>,
    seen: Vec<String>,
}

impl Running {
    pub fn spawn(cmd: &mut Command) -> Self {
        let mut child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn");
        let stderr = child.stderr.take().expect("stderr");
        let (tx, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if tx.send(plain(&line)).is_err() {
                    break;
                }
            }
        });
        Self {
            child: Some(child),
            lines,
            seen: Vec::new(),
        }
    }

    pub fn pid(&self) -> i32 {
        self.child.as_ref().map_or(0, |c| c.id() as i32)
    }

    /// Waits (up to `timeout`, a bound against a hung test, not a timing assertion) for
    /// a stderr line containing `needle`.
    pub fn wait_for_line(&mut self, needle: &str, timeout: Duration) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    let hit = line.contains(needle);
                    self.seen.push(line.clone());
                    if hit {
                        return line;
                    }
                }
                Err(RecvTimeoutError::Timeout) | Err(RecvTimeoutError::Disconnected) => panic!(
                    "no stderr line with {needle:?}; got:\n{}",
                    self.seen.join("\n")
                ),
            }
        }
    }

    pub fn signal(&self, sig: i32) {
        // SAFETY: a plain syscall on our own, not yet reaped, child.
        unsafe { libc_kill(self.pid(), sig) };
    }

    /// Waits for the exit; returns the status, stdout and all of stderr.
    pub fn finish(mut self) -> (std::process::ExitStatus, String, String) {
        let mut child = self.child.take().expect("running");
        let mut stdout = String::new();
        if let Some(mut out) = child.stdout.take() {
            std::io::Read::read_to_string(&mut out, &mut stdout).expect("stdout");
        }
        let status = child.wait().expect("wait");
        while let Ok(line) = self.lines.recv_timeout(Duration::from_secs(5)) {
            self.seen.push(line);
        }
        (status, stdout, self.seen.join("\n"))
    }
}

impl Drop for Running {
    /// A test that failed half-way still leaves nothing behind: SIGINT first (our
    /// binaries stop cleanly on it and remove their shared memory; a stopped one is
    /// continued), SIGKILL only if it has not ended within 3 s.
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            if let Ok(None) = c.try_wait() {
                // SAFETY: plain syscalls on our own, not yet reaped, child.
                unsafe {
                    libc_kill(c.id() as i32, SIGCONT);
                    libc_kill(c.id() as i32, SIGINT);
                }
                let end = Instant::now() + Duration::from_secs(3);
                while Instant::now() < end {
                    if let Ok(Some(_)) = c.try_wait() {
                        return;
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

pub const SIGINT: i32 = 2;
pub const SIGKILL: i32 = 9;
pub const SIGUSR1: i32 = 10;
pub const SIGTERM: i32 = 15;
pub const SIGCONT: i32 = 18;
pub const SIGSTOP: i32 = 19;

unsafe extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}
