//! Backend conformance: the suite of `hal::conformance`, the same bodies generic over
//! the rig, run against the in-process backend, the iceoryx2 transport (drive on a
//! thread, lockstep and real-time waiting) and the mock drive behind both. A backend
//! that passes them can be swapped in behind the controller.
//!
//! Below the suite, the cases only a transport has: a drive that is missing, gone,
//! silent, or answers twice; a second end; files left behind.

use std::time::Duration;

use hal::conformance::{Integrator, Rig, enabled, request, rig_config, rig_identity};
use hal::ipc::{ControllerEnd, DeviceEnd, IpcConfig, IpcError, Pacing, Received};
use hal::{DriveBackend, DriveCommand, DriveServer, ErrorKind, MockDrive, MockSettings};
use tdc_tests::rig::{InProcessRig, IpcRig, shm_files, unique_prefix};

fn integrator() -> Integrator {
    Integrator::default()
}

fn mock() -> MockDrive {
    MockDrive::new(MockSettings {
        gain: 0.02,
        lag_s: 0.005,
    })
}

hal::conformance_suite!(in_process, |_: &str, axes| InProcessRig::new(
    integrator, axes
));
hal::conformance_suite!(iceoryx2, |name: &str, axes| IpcRig::new(
    name,
    integrator,
    axes,
    Pacing::Lockstep
));
hal::conformance_suite!(iceoryx2_realtime_wait, |name: &str, axes| IpcRig::new(
    &format!("rt-{name}"),
    integrator,
    axes,
    Pacing::Realtime
));
hal::conformance_suite!(mock_in_process, |_: &str, axes| InProcessRig::new(
    mock, axes
));
hal::conformance_suite!(mock_iceoryx2, |name: &str, axes| IpcRig::new(
    &format!("mock-{name}"),
    mock,
    axes,
    Pacing::Realtime
));

/// Both backends give the same feedback, field for field, for the same commands.
#[test]
fn both_backends_answer_identically() {
    let mut a = InProcessRig::new(integrator, 3);
    let mut b = IpcRig::new("identical", integrator, 3, Pacing::Lockstep);
    let ra = {
        let r = request(&a, 1);
        a.backend().open_session(&r)
    }
    .expect("in-process");
    let rb = {
        let r = request(&b, 1);
        b.backend().open_session(&r)
    }
    .expect("iceoryx2");
    assert_eq!(ra, rb);
    for seq in 1..=200u64 {
        let k = seq as f64;
        let c = enabled(seq, seq - 1, 3, &[k.sin(), 0.5 * k.cos(), -1.0 / k]);
        assert_eq!(
            a.backend().exchange(&c).expect("in-process"),
            b.backend().exchange(&c).expect("iceoryx2")
        );
    }
}

/// A drive served by hand on a thread: `reply` makes the answers from each message.
fn drive_thread(
    config: &IpcConfig,
    mut reply: impl FnMut(&mut DeviceEnd, &mut DriveServer<Integrator>, Received) + Send + 'static,
) -> (
    std::sync::Arc<std::sync::atomic::AtomicBool>,
    std::thread::JoinHandle<u64>,
) {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = std::sync::Arc::clone(&stop);
    let cfg = config.clone();
    let handle = std::thread::spawn(move || {
        let mut end = DeviceEnd::open(&cfg).expect("drive end");
        let mut server =
            DriveServer::new(Integrator::default(), rig_config(1), rig_identity(), None)
                .expect("server");
        let mut taken = 0;
        while !flag.load(std::sync::atomic::Ordering::Relaxed) {
            if let Some(m) = end.receive(Duration::from_millis(10)).expect("receive") {
                taken += 1;
                reply(&mut end, &mut server, m);
            }
        }
        taken
    });
    (stop, handle)
}

#[test]
fn a_missing_drive_is_a_clear_error_naming_the_prefix() {
    let config = IpcConfig::new(&unique_prefix("missing-drive"));
    let end = ControllerEnd::open(
        &config,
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
    let mut rig = IpcRig::new("drive-left", integrator, 1, Pacing::Lockstep);
    {
        let r = request(&rig, 1);
        rig.backend().open_session(&r)
    }
    .expect("session");
    rig.backend()
        .exchange(&enabled(1, 0, 1, &[1.0]))
        .expect("served");
    let report = rig.stop_drive();
    assert_eq!(report.commands, 1);
    assert_eq!(report.sessions, 1);
    let err = rig
        .backend()
        .exchange(&enabled(2, 1, 1, &[1.0]))
        .expect_err("nobody serves");
    assert_eq!(err.kind, ErrorKind::PeerGone, "{err}");
    assert!(!rig.backend().drive_present());
    rig.restart_drive(None);
    assert!(rig.backend().drive_present());
    {
        let r = request(&rig, 2);
        rig.backend().open_session(&r)
    }
    .expect("session");
    let fb = rig
        .backend()
        .exchange(&enabled(3, 2, 1, &[1.0]))
        .expect("served again");
    assert_eq!(fb.answers_seq, 3);
}

#[test]
fn a_silent_drive_is_a_timeout() {
    let config = IpcConfig::new(&unique_prefix("silent-drive"));
    // Takes every message and never answers.
    let (stop, drive) = drive_thread(&config, |_, _, _| {});
    let mut end = ControllerEnd::open(
        &config,
        Duration::from_millis(100),
        Duration::from_millis(300),
    )
    .expect("open");
    end.wait_for_drive(|| true).expect("present");
    let req = hal::SessionRequest {
        session: 1,
        config: rig_config(1),
        controller: rig_identity(),
    };
    let err = end.open_session(&req).expect_err("no answer");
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
    // Before each true answer: an answer to an older command, and a reply to an older
    // session before the true reply; after each answer, a duplicate of it.
    let (stop, drive) = drive_thread(&config, |end, server, m| match m {
        Received::Session(req) => {
            let reply = server.on_session(&req, 0);
            let mut stale = reply;
            stale.session = req.session.wrapping_sub(1);
            end.send_reply(&stale).expect("send");
            end.send_reply(&reply).expect("send");
        }
        Received::Command(cmd) => {
            let answer = server.on_command(&cmd, 0);
            let mut stale = answer;
            stale.answers_seq = cmd.seq.wrapping_sub(1);
            stale.counts[0] = 999_999;
            end.send(&stale).expect("send");
            end.send(&answer).expect("send");
            end.send(&answer).expect("send");
        }
    });
    let mut end = ControllerEnd::open(&config, Duration::from_secs(10), Duration::from_secs(10))
        .expect("open");
    end.wait_for_drive(|| true).expect("present");
    let req = hal::SessionRequest {
        session: 9,
        config: rig_config(1),
        controller: rig_identity(),
    };
    assert_eq!(end.open_session(&req).expect("session").session, 9);
    let mut x = 0.0;
    for seq in 1..=50 {
        let fb = end
            .exchange(&enabled(seq, seq - 1, 1, &[1.0]))
            .expect("exchange");
        assert_eq!(fb.answers_seq, seq);
        x += 1.0 * 0.001;
        assert_eq!(fb.counts[0], (x * 1e6_f64).round() as u32);
    }
    // The stale reply, and per command the stale one before and the duplicate after
    // the answer (the last duplicate may still be on its way).
    assert!(end.discarded() >= 1 + 2 * 50 - 1, "{}", end.discarded());
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    drive.join().expect("drive");
}

#[test]
fn a_second_controller_or_drive_on_the_prefix_is_refused() {
    let mut rig = IpcRig::new("second-ends", integrator, 1, Pacing::Lockstep);
    let config = rig.config_ipc().clone();
    let s = Duration::from_secs(1);
    let err = ControllerEnd::open(&config, s, s).expect_err("second controller");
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
    assert_eq!(
        {
            let r = request(&rig, 1);
            rig.backend().open_session(&r)
        }
        .expect("session")
        .session,
        1
    );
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
        let mut rig = IpcRig::new("no-files", integrator, 1, Pacing::Lockstep);
        assert_eq!(rig.config_ipc(), &config);
        {
            let r = request(&rig, 1);
            rig.backend().open_session(&r)
        }
        .expect("session");
        assert!(
            !shm_files(&needle).is_empty(),
            "the instrument sees the pair's files while it runs"
        );
    }
    assert_eq!(shm_files(&needle), Vec::<String>::new());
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
    let err = ControllerEnd::open(&config, s, s).expect_err("refused");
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
