//! The real-time path allocates nothing: a counting global allocator, armed per thread,
//! over many cycles of the law and the in-process exchange, and over thousands of
//! real-time cycles with the recorder on.

use std::sync::atomic::AtomicBool;

use controller::NoClock;
use controller::recorder::{Layout as RecLayout, Overflow, Recorder};
use controller::runtime::{self, Ending, OverrunPolicy, Pacing};
use controller::timing::TimingStats;
use tdc_tests::counting::{Counting, count};
use tdc_tests::{in_process, preset};

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn the_counter_sees_an_allocation() {
    // The instrument works: a Vec inside `count` is seen.
    let (n, v) = count(|| vec![1u8; 64]);
    assert!(n >= 1 && v.len() == 64);
}

#[test]
fn law_and_in_process_exchange_allocate_nothing() {
    for (name, law) in [
        ("pendulum", "tdc"),
        ("pendulum", "tdcge"),
        ("jtm10", "tdcsa"),
        ("jtm10", "tdcge"),
        // RNEA, mass matrix, Cholesky and the friction solver on every substep.
        ("faraman-at2", "tdc"),
        ("faraman-at2", "tdcge"),
        // The realism: latency rings, the DAC, the current loop, cogging, the cyclic
        // error, the two-mass gears.
        ("jtm10-hw", "tdcsa"),
        ("faraman-at2-hw", "tdcge"),
    ] {
        let p = preset(
            name,
            &[
                &format!("controller.law=\"{law}\""),
                "plant.noise_counts=0.5",
                // The first 50 cycles wait for the drive's enable.
                "plant.enable_delay_s=0.05",
            ],
        );
        let mut ctl = in_process(&p);
        let (n, ok) = count(|| (0..20_000).all(|_| ctl.cycle(&NoClock).is_ok()));
        assert!(ok);
        assert_eq!(n, 0, "{name}/{law}: {n} allocations in 20 000 cycles");
    }
}

#[test]
fn following_a_waypoint_plan_allocates_nothing() {
    // The plan is built (and allocates) before; its evaluation, the path and goal
    // tolerances and the supervisor's transitions on the way do not.
    let p = preset("faraman-at2", &[]);
    let mut ctl = in_process(&p);
    let mut waypoints = Vec::new();
    for k in 1..=20 {
        let mut pos = [0.0; hal::MAX_AXES];
        let s = 0.02 * (f64::from(k) * 0.7).sin();
        pos[..3].copy_from_slice(&[s, std::f64::consts::FRAC_PI_4 + s, std::f64::consts::PI - s]);
        waypoints.push(controller::plan::Waypoint {
            t_s: f64::from(k),
            pos,
            vel: None,
            acc: None,
        });
    }
    ctl.follow(&waypoints, &["waist", "shoulder", "elbow"])
        .expect("accepted");
    let (n, ok) = count(|| (0..20_000).all(|_| ctl.cycle(&NoClock).is_ok()));
    assert!(ok, "{:?}", ctl.goal());
    assert_eq!(n, 0, "{n} allocations in 20 000 cycles");
}

#[test]
fn a_serving_loop_taking_goals_allocates_nothing() {
    // The serving loop's side of the command queues: taking a plan built elsewhere,
    // installing it from the current reference (preempting the one running), handing
    // back the old one and the goals' ends, a gain set, a setpoint stream, a halt and
    // its stop: no heap call.
    use controller::command::{self, Command};
    let p = preset("faraman-at2", &[]);
    let mut ctl = in_process(&p);
    ctl.serve();
    let (mut port, mut end) = command::channel();
    let plan = |t: f64, dq: f64| {
        let mut pos = [0.0; hal::MAX_AXES];
        pos[..3].copy_from_slice(&[dq, std::f64::consts::FRAC_PI_4, std::f64::consts::PI]);
        let w = [controller::plan::Waypoint {
            t_s: t,
            pos,
            vel: None,
            acc: None,
        }];
        Box::new(controller::plan::Plan::new(&ctl.last_reference(), &w, 3).expect("plan"))
    };
    // (The goals come once the loop runs: before its first cycle the supervisor is
    // still disabled and refuses them.)
    let mut retuned = p.controller;
    retuned.joint[1].k_d *= 1.2;
    let note = controller::recorder::Note::new("controller.joint.1.natural_frequency_rad_s=12");
    let mut first = Some(plan(1.0, 0.02));
    let mut second = Some(plan(0.5, -0.01));
    let (n, ok) = count(|| {
        let mut ok = true;
        for k in 0..3000 {
            // Staged from this thread: the queue's push does not allocate either.
            if k == 5
                && let Some(p) = first.take()
            {
                let _ = end.inbox.push(Command::Follow {
                    id: 1,
                    plan: p,
                    built_at: 5,
                });
            }
            if k == 300
                && let Some(p) = second.take()
            {
                let _ = end.inbox.push(Command::Follow {
                    id: 2,
                    plan: p,
                    built_at: 300,
                });
            }
            if k == 1000 {
                // A gain set online.
                let _ = end.inbox.push(Command::Retune {
                    id: 5,
                    params: retuned,
                    note,
                });
            }
            if k == 1500 {
                let _ = end.inbox.push(Command::Stream { id: 4, goal: 44 });
            }
            if (1501..1890).contains(&k) {
                // A setpoint every period, the waist creeping on at 1 mrad/s.
                let mut sp = api::Setpoint {
                    seq: k - 1500,
                    goal: 44,
                    axes: 3,
                    ..api::Setpoint::default()
                };
                sp.pos[..3].copy_from_slice(&[
                    -0.01 + 1e-6 * (k - 1500) as f64,
                    std::f64::consts::FRAC_PI_4,
                    std::f64::consts::PI,
                ]);
                sp.vel[0] = 1e-3;
                let _ = end.setpoints.push(sp);
            }
            if k == 1890 {
                let _ = end.inbox.push(Command::Halt { id: 3 });
            }
            port.before(&mut ctl);
            match ctl.cycle(&NoClock) {
                Ok(rec) => port.after(&ctl, &rec, 0),
                Err(_) => ok = false,
            }
        }
        ok
    });
    assert_eq!(port.setpoints_taken, 389, "every setpoint taken");
    assert_eq!(port.setpoints_skipped, 0);
    assert!(ok);
    assert_eq!(n, 0, "{n} allocations in 3000 serving cycles");
    // And it did what it was asked, in order.
    let mut seen = Vec::new();
    while let Ok(e) = end.outbox.pop() {
        seen.push(match e {
            command::Event::Accepted { id, .. } => format!("accepted {id}"),
            command::Event::Preempted { id, .. } => format!("preempted {id}"),
            command::Event::Succeeded { id, .. } => format!("succeeded {id}"),
            command::Event::Stopped { id, .. } => format!("stopped {id}"),
            command::Event::Applied { id, .. } => format!("applied {id}"),
            command::Event::Done(_) => "done".into(),
            other => format!("{other:?}"),
        });
    }
    assert_eq!(
        seen,
        [
            "accepted 1",
            "done",
            "preempted 1",
            "accepted 2",
            "done",
            "succeeded 2",
            "applied 5",
            "accepted 4",
            "preempted 4",
            "accepted 3",
            "stopped 3"
        ]
    );
}

#[test]
fn realtime_loop_with_recorder_allocates_nothing_on_its_thread() {
    let p = preset("pendulum", &[]);
    let mut ctl = in_process(&p);
    let dir = std::env::temp_dir().join(format!("tdc-alloc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    let path = dir.join("rt.csv");
    let layout = RecLayout {
        axis_names: vec!["joint1".into()],
        timing: true,
        ..RecLayout::default()
    };
    let (mut sink, recorder) =
        Recorder::start(&path, layout, 1 << 12, Overflow::DropAndCount).expect("recorder");
    let stop = AtomicBool::new(false);
    let mut timing = TimingStats::default();
    let cycles = 3000;
    let pacing = Pacing::Realtime {
        period_ns: 1_000_000,
        overrun: OverrunPolicy::Skip,
    };
    let (n, ending) = std::thread::scope(|s| {
        s.spawn(|| {
            count(|| {
                runtime::run(
                    &mut ctl,
                    cycles,
                    pacing,
                    Some(&mut sink),
                    &stop,
                    &AtomicBool::new(false),
                    &mut timing,
                )
            })
        })
        .join()
        .expect("loop thread")
    });
    assert_eq!(ending, Ending::Completed);
    assert_eq!(
        n, 0,
        "{n} allocations on the real-time thread in {cycles} cycles"
    );
    // Every cycle reached the writer (or was counted as lost: never silently gone).
    let lost = sink.lost();
    drop(sink);
    let rows = recorder.finish().expect("writer").rows;
    assert_eq!(rows + lost, timing.cycles, "rows {rows} + lost {lost}");
    assert_eq!(timing.cycles + timing.skipped_periods, ctl.cycles());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn publishing_the_state_stream_allocates_nothing_on_the_loop() {
    // The loop's side of the state stream is a copy into a queue; iceoryx2's loan and
    // its connection updates (a monitor coming, going) happen on the publisher thread.
    use controller::runtime::Observer as _;
    let prefix = tdc_tests::rig::unique_prefix("alloc-stream");
    let config = hal::ipc::IpcConfig::new(&prefix);
    let mut stream = controller::stream::StateStream::open(&config, &["joint1"]).expect("stream");
    let mut monitor = api::ipc::stream::StateMonitor::open(&config).expect("monitor");
    let mut record = controller::CycleRecord::default();
    // With the live figures' observer in front, as the controller binary runs it.
    let progress = controller::progress::Progress::default();
    let mut tee = controller::progress::Tee {
        first: Some(&mut stream),
        progress: &progress,
        axes: 1,
    };
    let (n, ()) = count(|| {
        for k in 0..2000 {
            record.error[0] = k as f64 * 1e-6;
            tee.cycle(&record, 0);
        }
    });
    assert_eq!(n, 0, "{n} allocations in 2000 samples");
    // And they reach a monitor.
    let mut got = 0;
    let end = std::time::Instant::now() + std::time::Duration::from_secs(5);
    while got < 100 && std::time::Instant::now() < end {
        while let Ok(Some(_)) = monitor.try_next() {
            got += 1;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    assert!(got >= 100, "{got} samples reached the monitor");
    drop(monitor);
    drop(stream);
    assert_eq!(
        tdc_tests::rig::shm_files(&config.file_prefix()),
        Vec::<String>::new()
    );
}
