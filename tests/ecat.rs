//! `ecat-drive` at start-up, as a process, on real raw sockets: every bus it cannot
//! serve is refused with a sentence that names the key or the SubDevice, and it leaves
//! nothing behind. The buses are veth pairs in a private network namespace
//! (`unshare -n`, root): one whose far end is silent (frames vanish, as on an open
//! port), and one whose far end returns every frame unprocessed with the source address
//! marked, as a loopback plug would (a bus with no SubDevice on it). A run against an
//! emulated CiA 402 drive is the by-hand live check of docs/ethercat.md.
//!
//! Build the binaries first (see `tdc_tests::bins`).

use std::process::{Command, Output};

use tdc_tests::bins::{self, plain};
use tdc_tests::rig::{shm_files, unique_prefix};

fn ecat_drive() -> Command {
    let mut c = Command::new(bins::bin("ecat-drive"));
    c.env("RUST_LOG", "info").env("NO_COLOR", "1");
    c
}

fn stderr(out: &Output) -> String {
    plain(&String::from_utf8_lossy(&out.stderr))
}

fn refused(out: &Output, parts: &[&str]) {
    let text = stderr(out);
    assert!(!out.status.success(), "must fail: {text}");
    for p in parts {
        assert!(text.contains(p), "{p:?} missing from: {text}");
    }
}

/// Runs `ecat-drive ARGS` in a fresh network namespace with the veth pair ecm0 (ours)
/// and ecm1, and `far` (a shell command) on ecm1.
fn in_netns(far: &str, args: &[&str]) -> Output {
    // The far end runs in the background with no stdio of ours (it would hold the
    // pipes open) and is killed when ecat-drive has ended (`$!`: the last background
    // process, the far end's; a non-interactive sh has no job table to ask).
    let script = format!(
        "set -e; ip link add ecm0 type veth peer name ecm1; ip link set lo up; \
         ip link set ecm0 up; ip link set ecm1 up; {far} \
         set +e; \"$0\" \"$@\"; rc=$?; [ -n \"$!\" ] && kill $! 2>/dev/null; exit $rc"
    );
    Command::new("unshare")
        .args(["-n", "sh", "-c", &script])
        .arg(bins::bin("ecat-drive"))
        .args(args)
        .env("RUST_LOG", "info")
        .env("NO_COLOR", "1")
        .output()
        .expect("unshare (util-linux) and ip (iproute2); root")
}

/// A loopback plug on ecm1: every EtherCAT frame back with the locally administered bit
/// of its source set, its datagrams untouched (working counter 0).
const PLUG: &str = "python3 -c '
import socket, os
s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(0x88A4))
s.bind((\"ecm1\", 0))
while True:
    f, a = s.recvfrom(2048)
    if a[2] == socket.PACKET_OUTGOING:
        continue
    f = bytearray(f); f[6] |= 2; s.send(bytes(f))
' < /dev/null > /dev/null 2>&1 & sleep 0.5;";

#[test]
fn a_bus_it_cannot_serve_is_refused_at_start_naming_the_key_or_the_subdevice() {
    let prefix = unique_prefix("ecat-start");
    let set_prefix = format!("runtime.service_prefix={prefix}");
    // A preset with no bus at all.
    let out = ecat_drive()
        .args(["--preset", "pendulum", "--set", &set_prefix])
        .output()
        .expect("spawn");
    refused(&out, &["preset pendulum", "no [ethercat] section"]);
    // An interface this machine does not have.
    let out = ecat_drive()
        .args(["--preset", "ecat-motor", "--set", &set_prefix])
        .args(["--set", "ethercat.interface=nosuch9"])
        .output()
        .expect("spawn");
    refused(
        &out,
        &[
            "ethercat.interface = \"nosuch9\"",
            "no such network interface",
        ],
    );
    // A bad key, through the same validation as every preset key.
    let out = ecat_drive()
        .args(["--preset", "ecat-motor", "--set", &set_prefix])
        .args(["--set", "ethercat.axis.0.increments_per_revolution=8192"])
        .output()
        .expect("spawn");
    refused(
        &out,
        &["ethercat.axis[0].increments_per_revolution", "8192"],
    );
    // A real drive is served in real time, and never without the drive watchdog.
    let out = ecat_drive()
        .args([
            "--preset",
            "ecat-motor",
            "--set",
            &set_prefix,
            "--mode",
            "lockstep",
        ])
        .output()
        .expect("spawn");
    refused(&out, &["runtime.mode = \"lockstep\"", "in real time"]);
    let out = ecat_drive()
        .args([
            "--preset",
            "ecat-motor",
            "--set",
            &set_prefix,
            "--watchdog-ms",
            "0",
        ])
        .output()
        .expect("spawn");
    refused(&out, &["the drive watchdog is off", "last torque"]);
    // A link that is down: every send fails; the discovery ends, it does not spin.
    let out = in_netns(
        "ip link set ecm0 down;",
        &["--preset", "ecat-motor", "--set", &set_prefix],
    );
    refused(&out, &["ecm0: discovering the SubDevices"]);
    // A port with nothing on it: the first frame of the discovery times out.
    let out = in_netns("", &["--preset", "ecat-motor", "--set", &set_prefix]);
    refused(&out, &["ecm0: discovering the SubDevices", "timeout"]);
    // A bus that answers with no SubDevice on it: the axis' position is empty.
    let out = in_netns(PLUG, &["--preset", "ecat-motor", "--set", &set_prefix]);
    refused(
        &out,
        &["axis 0 (motor1): no SubDevice at bus position 0 (0 found on the bus)"],
    );
    assert!(
        shm_files(&hal::ipc::IpcConfig::new(&prefix).file_prefix()).is_empty(),
        "a refused start opens no channel"
    );
}
