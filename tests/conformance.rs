//! Backend conformance: the same test bodies, generic over the backend, run against the
//! in-process backend and the iceoryx2 shared-memory transport. A backend that passes
//! them can be swapped in behind the controller.
//!
//! Below the generic bodies, the cases only a transport has: a drive that is missing,
//! gone, silent, or answers twice.

use std::time::Duration;

use hal::ipc::{ControllerEnd, DeviceEnd, IpcConfig, IpcError, Pacing, ServeSettings};
use hal::message::{
    FAULT_BAD_COMMAND, FAULT_SEQUENCE, FLAG_ENABLE, STATUS_ENABLED, STATUS_SAFE_OUTPUT,
};
use hal::{CommandMode, DeviceServer, DriveBackend, DriveCommand, DriveFeedback, ErrorKind};
use tdc_tests::rig::{
    DriveThread, InProcessRig, Integrator, IpcRig, PERIOD_S, Rig, shm_files, unique_prefix,
};

const PERIOD_NS: u64 = 1_000_000;

fn sync<R: Rig>(rig: &mut R, seq: u64) -> DriveFeedback {
    let axes = rig.axes();
    rig.backend()
        .exchange(&DriveCommand::sync(seq, CommandMode::Torque, axes))
        .expect("handshake")
}

fn enabled(seq: u64, cycle: u64, axes: usize, values: &[f64]) -> DriveCommand {
    let mut c = DriveCommand::zeroed(seq, cycle * PERIOD_NS, CommandMode::Torque, axes);
    c.flags = FLAG_ENABLE;
    c.value[..values.len()].copy_from_slice(values);
    c
}

/// The counts an [`Integrator`] reports after `n` periods of output `u`.
fn counts_after(n: u64, u: f64) -> u32 {
    let mut x = 0.0;
    for _ in 0..n {
        x += u * PERIOD_S;
    }
    (x * 1e6).round() as i64 as u32
}

// ---------------------------------------------------------------------------------------
// The bodies
// ---------------------------------------------------------------------------------------

fn handshake_answers_without_moving<R: Rig>(rig: &mut R) {
    let fb = sync(rig, 0);
    assert_eq!(fb.answers_seq, 0);
    assert_eq!(fb.status, STATUS_SAFE_OUTPUT);
    assert_eq!(fb.fault, 0);
    assert_eq!(fb.stamp_ns, 0, "a handshake does not advance the drive");
    assert_eq!(fb.axes as usize, rig.axes());
    let again = sync(rig, 0);
    assert_eq!(again, fb, "a second handshake sees the same, unmoved drive");
}

fn exchange_answers_each_command_in_order<R: Rig>(rig: &mut R) {
    sync(rig, 0);
    let axes = rig.axes();
    let u: Vec<f64> = (0..axes).map(|i| 1.0 + i as f64).collect();
    for seq in 1..=500u64 {
        let fb = rig
            .backend()
            .exchange(&enabled(seq, seq - 1, axes, &u))
            .expect("exchange");
        assert_eq!(
            fb.answers_seq, seq,
            "the feedback names the command it answers"
        );
        assert_eq!(fb.status, STATUS_ENABLED);
        assert_eq!(fb.fault, 0);
        assert_eq!(fb.stamp_ns, seq * PERIOD_NS, "one period per command");
        for (i, ui) in u.iter().enumerate() {
            assert_eq!(
                fb.counts[i],
                counts_after(seq, *ui),
                "axis {i} at seq {seq}"
            );
        }
        assert!(fb.counts[axes..].iter().all(|&c| c == 0));
    }
}

fn disabled_command_holds_the_safe_output<R: Rig>(rig: &mut R) {
    sync(rig, 0);
    let axes = rig.axes();
    let moved = rig
        .backend()
        .exchange(&enabled(1, 0, axes, &[2.0]))
        .expect("enabled");
    let mut off = DriveCommand::zeroed(2, PERIOD_NS, CommandMode::Torque, axes);
    off.value[0] = 50.0; // ignored: not enabled
    let fb = rig.backend().exchange(&off).expect("disabled");
    assert_eq!(fb.answers_seq, 2);
    assert_eq!(fb.status, STATUS_SAFE_OUTPUT);
    assert_eq!(
        fb.counts[0], moved.counts[0],
        "zero output: the integrator holds"
    );
    assert_eq!(fb.stamp_ns, 2 * PERIOD_NS, "time still passes");
}

fn malformed_command_is_answered_with_a_fault<R: Rig>(rig: &mut R) {
    let axes = rig.axes();
    let mut wrong_axes = enabled(0, 0, axes, &[1.0]);
    wrong_axes.axes = axes as u32 + 1;
    let mut not_finite = enabled(0, 0, axes, &[1.0]);
    not_finite.value[0] = f64::NAN;
    let mut unknown_flag = enabled(0, 0, axes, &[1.0]);
    unknown_flag.flags |= 1 << 7;
    let mut wrong_mode = enabled(0, 0, axes, &[1.0]);
    wrong_mode.mode = CommandMode::Voltage as u32;
    let mut reserved = enabled(0, 0, axes, &[1.0]);
    reserved.reserved = 3;
    for (what, mut bad) in [
        ("axis count", wrong_axes),
        ("NaN value", not_finite),
        ("unknown flag", unknown_flag),
        ("wrong mode", wrong_mode),
        ("reserved field", reserved),
    ] {
        let before = sync(rig, 0);
        bad.seq = 1;
        bad.stamp_ns = 0;
        let fb = rig
            .backend()
            .exchange(&bad)
            .unwrap_or_else(|e| panic!("{what}: a malformed command is still answered: {e}"));
        assert_eq!(fb.answers_seq, 1, "{what}");
        assert_ne!(fb.fault & FAULT_BAD_COMMAND, 0, "{what}: fault bit");
        assert_eq!(fb.status, STATUS_SAFE_OUTPUT, "{what}: safe output");
        assert_eq!(fb.counts, before.counts, "{what}: nothing applied");
    }
}

fn a_sequence_that_does_not_increase_is_a_fault<R: Rig>(rig: &mut R) {
    sync(rig, 0);
    let axes = rig.axes();
    let first = rig
        .backend()
        .exchange(&enabled(5, 0, axes, &[1.0]))
        .expect("seq 5");
    assert_eq!(first.fault, 0);
    let replay = rig
        .backend()
        .exchange(&enabled(5, 1, axes, &[1.0]))
        .expect("seq 5 again is answered");
    assert_eq!(replay.answers_seq, 5);
    assert_ne!(replay.fault & FAULT_SEQUENCE, 0);
    assert_eq!(replay.status, STATUS_SAFE_OUTPUT);
    assert_eq!(
        replay.counts, first.counts,
        "a replayed command is not applied"
    );
}

fn a_new_session_starts_the_sequence_again<R: Rig>(rig: &mut R) {
    // A controller runs, stops; another (restarted) one begins at seq 0 on the same drive.
    sync(rig, 0);
    let axes = rig.axes();
    let mut last = DriveFeedback::zeroed(axes);
    for seq in 1..=10 {
        last = rig
            .backend()
            .exchange(&enabled(seq, seq - 1, axes, &[1.0]))
            .expect("first session");
    }
    // The first session ends on a fault (a replay), which must not outlive it.
    let replay = rig
        .backend()
        .exchange(&enabled(3, 10, axes, &[1.0]))
        .expect("replay");
    assert_ne!(replay.fault & FAULT_SEQUENCE, 0);
    let fb = sync(rig, 0);
    assert_eq!(fb.fault, 0, "the new session starts without the old faults");
    assert_eq!(fb.counts, last.counts, "the drive kept its state");
    let fb = rig
        .backend()
        .exchange(&enabled(1, 0, axes, &[1.0]))
        .expect("second session");
    assert_eq!(fb.answers_seq, 1);
    assert_eq!(fb.fault, 0);
    assert_eq!(fb.status, STATUS_ENABLED);
}

fn a_restarted_drive_serves_from_its_initial_state<R: Rig>(rig: &mut R) {
    sync(rig, 0);
    let axes = rig.axes();
    for seq in 1..=20 {
        rig.backend()
            .exchange(&enabled(seq, seq - 1, axes, &[1.0]))
            .expect("before restart");
    }
    rig.restart_drive();
    // The controller carries on with its own sequence after a new handshake.
    let fb = sync(rig, 20);
    assert_eq!(fb.answers_seq, 20);
    assert_eq!(fb.counts[0], 0, "a fresh drive");
    assert_eq!(fb.fault, 0);
    for seq in 21..=30 {
        let fb = rig
            .backend()
            .exchange(&enabled(seq, seq - 1, axes, &[1.0]))
            .expect("after restart");
        assert_eq!(fb.answers_seq, seq);
        assert_eq!(fb.counts[0], counts_after(seq - 20, 1.0));
    }
}

macro_rules! conformance {
    ($($body:ident),* $(,)?) => {
        mod in_process {
            $(
                #[test]
                fn $body() {
                    for axes in [1, 3] {
                        super::$body(&mut tdc_tests::rig::InProcessRig::new(axes));
                    }
                }
            )*
        }
        mod iceoryx2 {
            $(
                #[test]
                fn $body() {
                    for axes in [1, 3] {
                        let name = format!("{}-{axes}", stringify!($body));
                        super::$body(&mut tdc_tests::rig::IpcRig::new(&name, axes));
                    }
                }
            )*
        }
    };
}

conformance!(
    handshake_answers_without_moving,
    exchange_answers_each_command_in_order,
    disabled_command_holds_the_safe_output,
    malformed_command_is_answered_with_a_fault,
    a_sequence_that_does_not_increase_is_a_fault,
    a_new_session_starts_the_sequence_again,
    a_restarted_drive_serves_from_its_initial_state,
);

/// Both backends give the same feedback, field for field, for the same commands.
#[test]
fn both_backends_answer_identically() {
    let mut a = InProcessRig::new(3);
    let mut b = IpcRig::new("identical", 3);
    assert_eq!(sync(&mut a, 0), sync(&mut b, 0));
    for seq in 1..=200u64 {
        let k = seq as f64;
        let c = enabled(seq, seq - 1, 3, &[k.sin(), 0.5 * k.cos(), -1.0 / k]);
        assert_eq!(
            a.backend().exchange(&c).expect("in-process"),
            b.backend().exchange(&c).expect("iceoryx2")
        );
    }
}

// ---------------------------------------------------------------------------------------
// What only a transport can do: lose its drive, hear it late or twice
// ---------------------------------------------------------------------------------------

#[test]
fn a_missing_drive_is_a_clear_error_naming_the_prefix() {
    let config = IpcConfig::new(&unique_prefix("missing-drive"));
    let end = ControllerEnd::open(
        &config,
        1,
        Duration::from_millis(100),
        Duration::from_millis(200),
    )
    .expect("open");
    let err = end.wait_for_drive(|| true).expect_err("no drive runs");
    assert!(matches!(err, IpcError::NoDrive { .. }), "{err:?}");
    let text = err.to_string();
    assert!(
        text.contains(&format!(
            "no drive answered on service prefix {}",
            config.service_prefix
        )),
        "{text}"
    );
    assert!(
        text.contains(&format!("--service-prefix {}", config.service_prefix)),
        "{text}"
    );
}

#[test]
fn a_drive_that_left_is_peer_gone_and_a_new_one_takes_over() {
    let mut rig = IpcRig::new("drive-left", 1);
    sync(&mut rig, 0);
    rig.backend()
        .exchange(&enabled(1, 0, 1, &[1.0]))
        .expect("served");
    let report = rig.stop_drive();
    assert_eq!(report.commands, 2);
    let err = rig
        .backend()
        .exchange(&enabled(2, 1, 1, &[1.0]))
        .expect_err("nobody serves");
    assert_eq!(err.kind, ErrorKind::PeerGone, "{err}");
    assert!(!rig.backend().drive_present());
    rig.restart_drive();
    assert!(rig.backend().drive_present());
    assert_eq!(sync(&mut rig, 2).answers_seq, 2);
    let fb = rig
        .backend()
        .exchange(&enabled(3, 2, 1, &[1.0]))
        .expect("served again");
    assert_eq!(fb.answers_seq, 3);
}

#[test]
fn a_silent_drive_is_a_timeout() {
    let config = IpcConfig::new(&unique_prefix("silent-drive"));
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = std::sync::Arc::clone(&stop);
    let cfg = config.clone();
    // Takes the commands and never answers.
    let drive = std::thread::spawn(move || {
        let mut end = DeviceEnd::open(&cfg).expect("drive end");
        let mut taken = 0u64;
        while !flag.load(std::sync::atomic::Ordering::Relaxed) {
            if end
                .receive(Duration::from_millis(10))
                .expect("receive")
                .is_some()
            {
                taken += 1;
            }
        }
        taken
    });
    let mut end = ControllerEnd::open(
        &config,
        1,
        Duration::from_millis(100),
        Duration::from_millis(300),
    )
    .expect("open");
    end.wait_for_drive(|| true).expect("present");
    let err = end
        .exchange(&DriveCommand::sync(0, CommandMode::Torque, 1))
        .expect_err("no answer");
    assert_eq!(err.kind, ErrorKind::Timeout, "{err}");
    let err = end
        .exchange(&enabled(1, 0, 1, &[1.0]))
        .expect_err("no answer");
    assert_eq!(err.kind, ErrorKind::Timeout, "{err}");
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    assert_eq!(drive.join().expect("drive"), 2);
}

#[test]
fn stale_and_duplicate_feedback_is_never_taken_for_the_answer() {
    let config = IpcConfig::new(&unique_prefix("stale-feedback"));
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = std::sync::Arc::clone(&stop);
    let cfg = config.clone();
    // Before each true answer: an answer to an older command, then a wrong-axes message
    // claiming a seq far ahead; after it, a duplicate of the true answer.
    let drive = std::thread::spawn(move || {
        let mut end = DeviceEnd::open(&cfg).expect("drive end");
        let mut server = DeviceServer::new(Integrator::new(1), PERIOD_S);
        while !flag.load(std::sync::atomic::Ordering::Relaxed) {
            let Some(cmd) = end.receive(Duration::from_millis(10)).expect("receive") else {
                continue;
            };
            let answer = server.answer(&cmd, hal::Advance::Period);
            let mut stale = answer;
            stale.answers_seq = cmd.seq.wrapping_sub(1);
            stale.counts[0] = 999_999;
            end.send(&stale).expect("send");
            end.send(&answer).expect("send");
            end.send(&answer).expect("send");
        }
    });
    let mut end = ControllerEnd::open(&config, 1, Duration::from_secs(10), Duration::from_secs(10))
        .expect("open");
    end.wait_for_drive(|| true).expect("present");
    end.exchange(&DriveCommand::sync(0, CommandMode::Torque, 1))
        .expect("sync");
    for seq in 1..=50 {
        let fb = end
            .exchange(&enabled(seq, seq - 1, 1, &[1.0]))
            .expect("exchange");
        assert_eq!(fb.answers_seq, seq);
        assert_eq!(fb.counts[0], counts_after(seq, 1.0));
    }
    // Per command after the first handshake: the stale one before and the duplicate
    // after the answer (the last duplicate may still be on its way).
    assert!(end.discarded() >= 2 * 50 - 1, "{}", end.discarded());
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    drive.join().expect("drive");
}

#[test]
fn a_second_controller_or_drive_on_the_prefix_is_refused() {
    let mut rig = IpcRig::new("second-ends", 1);
    let config = rig.config().clone();
    let s = Duration::from_secs(1);
    let err = ControllerEnd::open(&config, 1, s, s).expect_err("second controller");
    assert!(
        matches!(
            err,
            IpcError::Taken {
                role: "publisher",
                peer: "controller",
                ..
            }
        ),
        "{err:?}"
    );
    assert!(err.to_string().contains(&config.service_prefix), "{err}");
    let err = DeviceEnd::open(&config).expect_err("second drive");
    assert!(
        matches!(
            err,
            IpcError::Taken {
                role: "publisher",
                peer: "drive",
                ..
            }
        ),
        "{err:?}"
    );
    // The refused ends disturbed nothing.
    assert_eq!(sync(&mut rig, 0).answers_seq, 0);
    assert_eq!(
        rig.backend()
            .exchange(&enabled(1, 0, 1, &[1.0]))
            .expect("still served")
            .answers_seq,
        1
    );
}

#[test]
fn a_stopped_pair_leaves_no_files() {
    let prefix = unique_prefix("no-files");
    let config = IpcConfig::new(&prefix);
    let needle = config.file_prefix();
    assert!(shm_files(&needle).is_empty());
    {
        let mut rig = IpcRig::new("no-files", 1);
        assert_eq!(rig.config(), &config);
        sync(&mut rig, 0);
        assert!(
            !shm_files(&needle).is_empty(),
            "the instrument sees the pair's files while it runs"
        );
    }
    assert_eq!(shm_files(&needle), Vec::<String>::new());
}

#[test]
fn the_watchdog_holds_the_safe_output_when_commands_stop() {
    let config = IpcConfig::new(&unique_prefix("watchdog"));
    let drive = DriveThread::start(
        &config,
        Integrator::new(1),
        ServeSettings::new(Pacing::Lockstep, Some(Duration::from_millis(20))),
    );
    let mut end = ControllerEnd::open(&config, 1, Duration::from_secs(10), Duration::from_secs(10))
        .expect("open");
    end.wait_for_drive(|| true).expect("present");
    end.exchange(&DriveCommand::sync(0, CommandMode::Torque, 1))
        .expect("sync");
    let fb = end.exchange(&enabled(1, 0, 1, &[1.0])).expect("enabled");
    assert_eq!(fb.fault, 0);
    // Well past the watchdog time without a command.
    std::thread::sleep(Duration::from_millis(200));
    let late = end.exchange(&enabled(2, 1, 1, &[1.0])).expect("answered");
    assert_ne!(late.fault & hal::message::FAULT_WATCHDOG, 0);
    assert_eq!(
        late.status, STATUS_SAFE_OUTPUT,
        "a late command is not applied"
    );
    assert_eq!(late.counts, fb.counts);
    // Until a new session begins.
    let fb = end
        .exchange(&DriveCommand::sync(2, CommandMode::Torque, 1))
        .expect("sync");
    assert_eq!(fb.fault, 0);
    let fb = end
        .exchange(&enabled(3, 2, 1, &[1.0]))
        .expect("enabled again");
    assert_eq!(fb.status, STATUS_ENABLED);
    // A disabling command disarms it: the drive already holds its safe output.
    end.exchange(&DriveCommand::zeroed(
        4,
        3 * PERIOD_NS,
        CommandMode::Torque,
        1,
    ))
    .expect("disabled");
    std::thread::sleep(Duration::from_millis(100));
    let report = drive.stop();
    assert_eq!(report.watchdog_trips, 1);
}

#[test]
fn a_service_made_with_room_for_more_publishers_is_refused() {
    // `::iceoryx2`: this file has a module of that name (the conformance bodies).
    use ::iceoryx2::prelude::*;
    // A third process came first and created the command service with room for two
    // publishers, to inject commands beside the controller's.
    let config = IpcConfig::new(&unique_prefix("foreign-service"));
    let mut ice = ::iceoryx2::config::Config::default();
    ice.global.prefix = FileName::new(config.file_prefix().as_bytes()).expect("prefix");
    let node = NodeBuilder::new()
        .config(&ice)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .expect("node");
    let service = node
        .service_builder(&ServiceName::new(&config.command_service()).expect("name"))
        .publish_subscribe::<DriveCommand>()
        .max_publishers(2)
        .max_subscribers(1)
        .history_size(0)
        .subscriber_max_buffer_size(4)
        .subscriber_max_borrowed_samples(1)
        .enable_safe_overflow(true)
        .create()
        .expect("foreign service");
    let s = Duration::from_secs(1);
    let err = ControllerEnd::open(&config, 1, s, s).expect_err("refused");
    assert!(
        matches!(&err, IpcError::Incompatible { service, .. } if *service == config.command_service()),
        "{err:?}"
    );
    assert!(err.to_string().contains("max_publishers 2"), "{err}");
    let err = DeviceEnd::open(&config).expect_err("refused");
    assert!(matches!(err, IpcError::Incompatible { .. }), "{err:?}");
    drop((service, node));
    // SAFETY: the only node of this private domain is gone.
    let _ = unsafe { ::iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(&ice) };
    assert_eq!(shm_files(&config.file_prefix()), Vec::<String>::new());
}
