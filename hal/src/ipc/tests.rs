use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use super::*;
use crate::DriveBackend;
use crate::handshake::tests::rotary;
use crate::message::{
    CommandMode, DriveCommand, FLAG_ENABLE, Identity, SessionRequest, Status, VERDICT_ACCEPTED,
};
use crate::server::DriveServer;
use crate::server::tests::Log;

fn prefix(name: &str) -> IpcConfig {
    IpcConfig::new(&format!("haltest-{name}-{}", std::process::id()))
}

fn request() -> SessionRequest {
    SessionRequest {
        session: 42,
        config: rotary(1),
        controller: Identity::new("test", "0"),
    }
}

fn serve(
    config: IpcConfig,
    pacing: Pacing,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<(ServeReport, f64)> {
    std::thread::spawn(move || {
        // iceoryx2's ipc ports are not Send: each end lives on the thread that opened it.
        let mut end = DeviceEnd::open(&config).expect("drive end");
        let mut server =
            DriveServer::new(Log::default(), rotary(1), Identity::new("log", "0"), None)
                .expect("server");
        let report = end
            .serve(
                &mut server,
                &ServeSettings::new(pacing),
                &stop,
                &AtomicBool::new(false),
                &mut |_| {},
            )
            .expect("serve");
        (report, server.device().x)
    })
}

fn enabled(seq: u64, stamp: u64) -> DriveCommand {
    let mut c = DriveCommand::zeroed(seq, stamp, CommandMode::Torque, 1);
    c.flags = FLAG_ENABLE;
    c.value[0] = 1.0;
    c
}

#[test]
fn exchange_answers_each_command_and_a_second_controller_is_refused() {
    let config = prefix("exchange");
    let stop = Arc::new(AtomicBool::new(false));
    let drive = serve(config.clone(), Pacing::Lockstep, Arc::clone(&stop));
    let s = Duration::from_secs(5);
    let mut ctl = ControllerEnd::open(&config, s, s).expect("controller end");
    ctl.wait_for_drive(|| true).expect("drive present");
    let reply = ctl.open_session(&request()).expect("handshake");
    assert_eq!(reply.verdict, VERDICT_ACCEPTED);
    assert_eq!(reply.session, 42);
    for seq in 1..=100 {
        let fb = ctl
            .exchange(&enabled(seq, (seq - 1) * 1_000_000))
            .expect("exchange");
        assert_eq!(fb.answers_seq, seq);
        assert_eq!(fb.status(), Status::ENABLED);
        assert_eq!(fb.counts[0], seq as u32);
    }
    let second = ControllerEnd::open(&config, s, s);
    assert!(
        matches!(
            second,
            Err(IpcError::Taken {
                role: "publisher",
                ..
            })
        ),
        "{second:?}"
    );
    stop.store(true, Ordering::Relaxed);
    let (report, _) = drive.join().expect("drive thread");
    assert_eq!(report.commands, 100);
    assert_eq!(report.sessions, 1);
}

#[test]
fn realtime_serving_advances_by_the_command_stamps_not_by_message_arrival() {
    // Commands stamped 1 ms apart but sent at irregular wall-clock intervals: the
    // device must integrate exactly 1 ms per command, as a drive sampling on the
    // controller's period grid would.
    let config = prefix("stamps");
    let stop = Arc::new(AtomicBool::new(false));
    let drive = serve(config.clone(), Pacing::Realtime, Arc::clone(&stop));
    let s = Duration::from_secs(5);
    let mut ctl = ControllerEnd::open(&config, s, s).expect("controller end");
    ctl.wait_for_drive(|| true).expect("drive present");
    ctl.open_session(&request()).expect("handshake");
    for seq in 1..=40u64 {
        // 0, 0.5, 1, …, 3 ms between sends.
        std::thread::sleep(Duration::from_micros((seq % 7) * 500));
        let fb = ctl
            .exchange(&enabled(seq, (seq - 1) * 1_000_000))
            .expect("exchange");
        assert_eq!(fb.counts[0], seq as u32, "after {seq} commands");
    }
    stop.store(true, Ordering::Relaxed);
    let (_, integral) = drive.join().expect("drive thread");
    assert!((integral - 0.040).abs() < 1e-12, "{integral}");
}

#[test]
fn a_missing_drive_is_named_with_the_prefix() {
    let config = prefix("missing");
    let ctl = ControllerEnd::open(
        &config,
        Duration::from_millis(50),
        Duration::from_millis(50),
    )
    .expect("controller end");
    let err = ctl.wait_for_drive(|| true).expect_err("no drive");
    let text = err.to_string();
    assert!(text.contains(&config.service_prefix), "{text}");
    assert!(text.contains("--service-prefix"), "{text}");
}

#[test]
fn regression_a_wait_shorter_than_a_microsecond_does_not_block_for_ever() {
    // The listener's timed wait turned a timeout under 1 µs into "no timeout": a drive
    // polling right up to its deadline hung for good (seen with --wake-early-us 1000).
    let (tx, rx) = std::sync::mpsc::channel();
    let config = IpcConfig {
        spin: Duration::ZERO,
        ..prefix("sub-us-wait")
    };
    let waiter = std::thread::spawn(move || {
        let mut end = DeviceEnd::open(&config).expect("drive end");
        for _ in 0..1000 {
            // No spin: straight to the listener with what is left of 900 ns.
            assert!(
                end.receive(Duration::from_nanos(900))
                    .expect("receive")
                    .is_none()
            );
        }
        let _ = tx.send(());
    });
    rx.recv_timeout(Duration::from_secs(30))
        .expect("1000 waits of 900 ns returned (none blocked for ever)");
    waiter.join().expect("waiter");
}
