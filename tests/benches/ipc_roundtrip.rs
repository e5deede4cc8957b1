//! The iceoryx2 transport, measured in one run (`cargo bench -p tdc-tests --bench
//! ipc_roundtrip`; the plant-sim binary must be built: `cargo build --release -p
//! plant-sim -p controller`):
//!
//! 1. the yardstick: a bare iceoryx2 ping-pong of the same messages between two
//!    processes, with the same service settings and the same spin-then-block wait;
//! 2. the service's lockstep round trip, `ControllerEnd::exchange` against a drive
//!    process serving `DeviceEnd::serve` + `DeviceServer` (an integrator drive, so that
//!    only the service's own work is added to the yardstick);
//! 3. lockstep throughput in control cycles per second on the 3-DOF arm preset
//!    (`faraman-at2`): the full controller cycle (trajectory, law, encoder decoding)
//!    against the real `plant-sim` binary in its own process, and in-process as a
//!    reference;
//! 4. heap allocations per cycle on both ends over the iceoryx2 path, counted by a
//!    global allocator in both processes (the drive process is this binary in its
//!    drive role, running the same serve loop as plant-sim).
//!
//! The child processes are this same executable, selected by `TDC_BENCH_ROLE`.
//! Environment: `TDC_BENCH_N` (round trips, default 200000), `TDC_BENCH_CYCLES`
//! (throughput cycles, default 200000), `TDC_BENCH_SPIN_US` (default 100).

#![allow(clippy::print_stdout)]

use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use controller::NoClock;
use controller::cycle::Controller;
use hal::conformance::{Integrator, rig_config};
use hal::ipc::{ControllerEnd, DeviceEnd, IpcConfig, Pacing, ServeSettings};
use hal::message::FLAG_ENABLE;
use hal::{
    CommandMode, DriveBackend, DriveCommand, DriveConfig, DriveDevice, DriveFeedback, DriveServer,
};
use iceoryx2::prelude::*;
use plant_sim::SimPlant;
use tdc_tests::counting::{Counting, arm, disarm};
use tdc_tests::{bins, preset};

#[global_allocator]
static GLOBAL: Counting = Counting;

// ---------------------------------------------------------------------------------------
// Settings
// ---------------------------------------------------------------------------------------

fn env_u64(key: &str, default: u64) -> u64 {
    std::env::var(key)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn spin() -> Duration {
    Duration::from_micros(env_u64("TDC_BENCH_SPIN_US", 100))
}

const WARMUP: u64 = 20_000;
const TIMEOUT: Duration = Duration::from_secs(10);

// ---------------------------------------------------------------------------------------
// 1. The bare ping-pong: iceoryx2 only, the same settings as hal::ipc
// ---------------------------------------------------------------------------------------

type Ipc = ipc::Service;

struct Bare<
    Out: core::fmt::Debug + ZeroCopySend + 'static,
    In: core::fmt::Debug + ZeroCopySend + 'static,
> {
    publisher: iceoryx2::port::publisher::Publisher<Ipc, Out, ()>,
    subscriber: iceoryx2::port::subscriber::Subscriber<Ipc, In, ()>,
    notifier: iceoryx2::port::notifier::Notifier<Ipc>,
    listener: iceoryx2::port::listener::Listener<Ipc>,
    out_service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, Out, ()>,
    in_service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, In, ()>,
    _events: [iceoryx2::service::port_factory::event::PortFactory<Ipc>; 2],
    _node: Node<Ipc>,
    spin: Duration,
}

impl<Out, In> Bare<Out, In>
where
    Out: core::fmt::Debug + ZeroCopySend + Copy + 'static,
    In: core::fmt::Debug + ZeroCopySend + Copy + 'static,
{
    fn config(prefix: &str) -> iceoryx2::config::Config {
        let mut config = iceoryx2::config::Config::default();
        config.global.prefix =
            FileName::new(format!("tdcbare_{prefix}_").as_bytes()).expect("prefix");
        config
    }

    /// Removes the domain's persistent node-counter segment once both ends are gone
    /// (as `hal::ipc` does for its own domains), so that the benchmark leaves no files.
    fn remove_domain(prefix: &str) {
        let config = Self::config(prefix);
        let mut nodes = 0;
        let _ = Node::<Ipc>::list(&config, |_| {
            nodes += 1;
            CallbackProgression::Stop
        });
        if nodes == 0 {
            // SAFETY: no node of the domain exists any more (see hal::ipc::Domain).
            let _ = unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Ipc>(&config) };
        }
    }

    fn open(prefix: &str, out_name: &str, in_name: &str) -> Self {
        let config = Self::config(prefix);
        let node = NodeBuilder::new()
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .expect("node");
        let pubsub = |name: &str| {
            node.service_builder(&ServiceName::new(name).expect("name"))
                .publish_subscribe::<Out>()
                .max_publishers(1)
                .max_subscribers(1)
                .history_size(0)
                .subscriber_max_buffer_size(4)
                .subscriber_max_borrowed_samples(1)
                .enable_safe_overflow(true)
                .open_or_create()
                .expect("service")
        };
        let out_service = pubsub(out_name);
        let in_service = node
            .service_builder(&ServiceName::new(in_name).expect("name"))
            .publish_subscribe::<In>()
            .max_publishers(1)
            .max_subscribers(1)
            .history_size(0)
            .subscriber_max_buffer_size(4)
            .subscriber_max_borrowed_samples(1)
            .enable_safe_overflow(true)
            .open_or_create()
            .expect("service");
        let event = |name: &str| {
            node.service_builder(&ServiceName::new(name).expect("name"))
                .event()
                .max_notifiers(1)
                .max_listeners(1)
                .open_or_create()
                .expect("event")
        };
        let out_event = event(out_name);
        let in_event = event(in_name);
        Self {
            publisher: out_service
                .publisher_builder()
                .max_loaned_samples(1)
                .create()
                .expect("publisher"),
            subscriber: in_service
                .subscriber_builder()
                .buffer_size(4)
                .create()
                .expect("subscriber"),
            notifier: out_event.notifier_builder().create().expect("notifier"),
            listener: in_event.listener_builder().create().expect("listener"),
            out_service,
            in_service,
            _events: [out_event, in_event],
            _node: node,
            spin: spin(),
        }
    }

    fn send(&self, v: Out) {
        let n = self
            .publisher
            .loan_uninit()
            .expect("loan")
            .write_payload(v)
            .send()
            .expect("send");
        if n > 0 {
            self.notifier.notify().expect("notify");
        }
    }

    /// The whole message, as a real receiver reads it (`black_box`: a ping-pong that
    /// only looked at the sequence number would touch one cache line of shared memory
    /// where the service, which validates and uses every field, touches two).
    fn receive(&self) -> In {
        let spin_end = Instant::now() + self.spin;
        loop {
            if let Some(s) = self.subscriber.receive().expect("receive") {
                return std::hint::black_box(*s.payload());
            }
            if Instant::now() >= spin_end {
                break;
            }
            core::hint::spin_loop();
        }
        loop {
            let _ = self.listener.timed_wait(|_| {}, TIMEOUT);
            if let Some(s) = self.subscriber.receive().expect("receive") {
                return std::hint::black_box(*s.payload());
            }
        }
    }

    fn peer_subscribed(&self) -> bool {
        use iceoryx2::prelude::PortFactory as _;
        self.out_service.dynamic_config().number_of_subscribers() > 0
            && self.in_service.dynamic_config().number_of_publishers() > 0
    }
}

fn pong_role(prefix: &str) {
    let end = Bare::<DriveFeedback, DriveCommand>::open(prefix, "bare/feedback", "bare/command");
    ready();
    let mut fb = DriveFeedback::zeroed(1);
    loop {
        let c = end.receive();
        if c.seq == u64::MAX {
            break;
        }
        fb.answers_seq = c.seq;
        fb.stamp_ns = c.stamp_ns;
        end.send(fb);
    }
}

// ---------------------------------------------------------------------------------------
// The drive role: DeviceEnd::serve, counting its allocations after the warm-up
// ---------------------------------------------------------------------------------------

/// A device that arms the allocation counter of the serving thread after `warmup`
/// commands, and counts the commands after it.
#[derive(Debug)]
struct Counted<D> {
    inner: D,
    writes: u64,
    warmup: u64,
}

impl<D: DriveDevice> DriveDevice for Counted<D> {
    fn configure(&mut self, config: &DriveConfig) -> Result<(), hal::DeviceError> {
        self.inner.configure(config)
    }
    fn safe_stop(&mut self, reason: hal::Faults, at_ns: u64) {
        self.inner.safe_stop(reason, at_ns);
    }
    fn write(&mut self, output: &[f64], at_ns: u64) -> Result<hal::Written, hal::DeviceError> {
        self.writes += 1;
        if self.writes == self.warmup {
            arm();
        }
        self.inner.write(output, at_ns)
    }
    fn read(&mut self, counts: &mut [u32], at_ns: u64) -> Result<(), hal::DeviceError> {
        self.inner.read(counts, at_ns)
    }
}

fn drive_role<D: DriveDevice>(prefix: &str, device: D, config: DriveConfig) {
    let mut end = DeviceEnd::open(&IpcConfig {
        service_prefix: prefix.to_owned(),
        spin: spin(),
    })
    .expect("drive end");
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    // The parent closes our stdin to stop us.
    std::thread::spawn(move || {
        let _ = std::io::stdin().read_to_end(&mut Vec::new());
        flag.store(true, Ordering::Relaxed);
    });
    let mut server = DriveServer::new(
        Counted {
            inner: device,
            writes: 0,
            warmup: WARMUP,
        },
        config,
        hal::conformance::rig_identity(),
        None,
    )
    .expect("server");
    ready();
    end.serve(
        &mut server,
        &ServeSettings::new(Pacing::Lockstep),
        &stop,
        &AtomicBool::new(false),
        &mut |_| {},
    )
    .expect("serve");
    let (allocs, frees) = disarm();
    let counted = server.device().writes.saturating_sub(WARMUP - 1);
    println!("ALLOCS {allocs} {frees} {counted}");
}

fn ready() {
    println!("READY");
    let _ = std::io::stdout().flush();
}

/// This executable in a role; waits for its READY line.
fn spawn_role(
    role: &str,
    prefix: &str,
    extra: &[(&str, &str)],
) -> (Child, BufReader<std::process::ChildStdout>) {
    let mut cmd = Command::new(std::env::current_exe().expect("exe"));
    cmd.env("TDC_BENCH_ROLE", role)
        .env("TDC_BENCH_PREFIX", prefix)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit());
    for (k, v) in extra {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().expect("spawn role");
    let mut out = BufReader::new(child.stdout.take().expect("stdout"));
    let mut line = String::new();
    out.read_line(&mut line).expect("ready line");
    assert_eq!(line.trim(), "READY", "role {role}");
    (child, out)
}

/// Closes the child's stdin, reads its ALLOCS line, reaps it.
fn finish_role(
    mut child: Child,
    mut out: BufReader<std::process::ChildStdout>,
) -> Option<(u64, u64, u64)> {
    drop(child.stdin.take());
    let mut text = String::new();
    let _ = out.read_to_string(&mut text);
    let status = child.wait().expect("wait");
    assert!(status.success(), "role exited with {status}");
    text.lines().find_map(|l| {
        let mut it = l
            .strip_prefix("ALLOCS ")?
            .split(' ')
            .map(|v| v.parse::<u64>().ok());
        Some((it.next()??, it.next()??, it.next()??))
    })
}

// ---------------------------------------------------------------------------------------
// Statistics
// ---------------------------------------------------------------------------------------

struct Stats {
    p50: f64,
    p99: f64,
    p999: f64,
    mean: f64,
    max: f64,
}

fn stats(mut ns: Vec<u32>) -> Stats {
    ns.sort_unstable();
    let q = |p: f64| ns[((ns.len() as f64 - 1.0) * p).round() as usize] as f64 / 1000.0;
    let mean = ns.iter().map(|&v| v as f64).sum::<f64>() / ns.len() as f64 / 1000.0;
    Stats {
        p50: q(0.5),
        p99: q(0.99),
        p999: q(0.999),
        mean,
        max: *ns.last().unwrap_or(&0) as f64 / 1000.0,
    }
}

fn row(name: &str, s: &Stats) {
    println!(
        "{name:<44} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>10.1}",
        s.p50, s.p99, s.p999, s.mean, s.max
    );
}

fn command(seq: u64) -> DriveCommand {
    let mut c = DriveCommand::zeroed(seq, seq * 1_000_000, CommandMode::Torque, 1);
    c.flags = FLAG_ENABLE;
    c.value[0] = 1.0;
    c
}

// ---------------------------------------------------------------------------------------
// The measurements
// ---------------------------------------------------------------------------------------

/// The bare ping-pong and the service, set up side by side and measured in alternating
/// blocks, so that a change of background load hits both alike.
/// Round trips of both pairs, and the heap traffic of the service's two ends.
struct RoundTrips {
    bare: Stats,
    service: Stats,
    /// (allocations, frees) of the controller thread over the measured exchanges.
    controller_heap: (u64, u64),
    /// (allocations, frees, commands) of the drive's serving thread.
    drive_heap: Option<(u64, u64, u64)>,
}

fn round_trips(n: u64) -> RoundTrips {
    const BLOCK: u64 = 10_000;
    let bare_prefix = format!("bench-bare-{}", std::process::id());
    let (pong, pong_out) = spawn_role("pong", &bare_prefix, &[]);
    let ping =
        Bare::<DriveCommand, DriveFeedback>::open(&bare_prefix, "bare/command", "bare/feedback");
    while !ping.peer_subscribed() {
        std::thread::sleep(Duration::from_millis(1));
    }
    let svc_prefix = format!("bench-svc-{}", std::process::id());
    let (drive, drive_out) = spawn_role("drive", &svc_prefix, &[]);
    let config = IpcConfig {
        service_prefix: svc_prefix,
        spin: spin(),
    };
    let mut end = ControllerEnd::open(&config, TIMEOUT, TIMEOUT).expect("controller end");
    end.wait_for_drive(|| true).expect("drive");
    let request = hal::SessionRequest {
        session: 1,
        config: rig_config(1),
        controller: hal::conformance::rig_identity(),
    };
    end.open_session(&request).expect("handshake");

    let mut bare = Vec::with_capacity(n as usize);
    let mut svc = Vec::with_capacity(n as usize);
    let mut counts = (0, 0);
    let (mut bare_seq, mut svc_seq) = (0u64, 0u64);
    let mut bare_round = |count: u64, keep: &mut Vec<u32>| {
        for _ in 0..count {
            bare_seq += 1;
            let t0 = Instant::now();
            ping.send(command(bare_seq));
            let fb = ping.receive();
            let dt = t0.elapsed().as_nanos() as u32;
            assert_eq!(fb.answers_seq, bare_seq);
            if keep.len() < keep.capacity() {
                keep.push(dt);
            }
        }
    };
    let mut svc_round = |count: u64, keep: &mut Vec<u32>, counts: &mut (u64, u64), armed: bool| {
        if armed {
            arm();
        }
        for _ in 0..count {
            svc_seq += 1;
            let t0 = Instant::now();
            let fb = end.exchange(&command(svc_seq)).expect("exchange");
            let dt = t0.elapsed().as_nanos() as u32;
            assert_eq!(fb.answers_seq, svc_seq);
            if keep.len() < keep.capacity() {
                // Into reserved capacity: no allocation.
                keep.push(dt);
            }
        }
        if armed {
            let (a, f) = disarm();
            counts.0 += a;
            counts.1 += f;
        }
    };
    // Warm-up, not kept.
    bare_round(WARMUP, &mut Vec::new());
    svc_round(WARMUP, &mut Vec::new(), &mut counts, false);
    let mut done = 0;
    while done < n {
        let k = BLOCK.min(n - done);
        bare_round(k, &mut bare);
        svc_round(k, &mut svc, &mut counts, true);
        done += k;
    }
    ping.send(command(u64::MAX));
    let _ = finish_role(pong, pong_out);
    drop(ping);
    Bare::<DriveCommand, DriveFeedback>::remove_domain(&bare_prefix);
    drop(end);
    let drive_heap = finish_role(drive, drive_out);
    RoundTrips {
        bare: stats(bare),
        service: stats(svc),
        controller_heap: counts,
        drive_heap,
    }
}

/// Cycles per second of `cycles` full controller cycles on `backend`.
fn throughput<B: DriveBackend>(ctl: &mut Controller<B>, cycles: u64) -> (f64, (u64, u64)) {
    for _ in 0..WARMUP {
        ctl.cycle(&NoClock).expect("cycle");
    }
    arm();
    let t0 = Instant::now();
    for _ in 0..cycles {
        ctl.cycle(&NoClock).expect("cycle");
    }
    let dt = t0.elapsed().as_secs_f64();
    let counts = disarm();
    ctl.stop().expect("stop");
    (cycles as f64 / dt, counts)
}

fn per(n: (u64, u64), cycles: u64) -> String {
    format!(
        "{:.3} allocations + {:.3} frees",
        n.0 as f64 / cycles as f64,
        n.1 as f64 / cycles as f64
    )
}

fn main() {
    match std::env::var("TDC_BENCH_ROLE").as_deref() {
        Ok("pong") => {
            return pong_role(&std::env::var("TDC_BENCH_PREFIX").expect("prefix"));
        }
        Ok("drive") => {
            let prefix = std::env::var("TDC_BENCH_PREFIX").expect("prefix");
            match std::env::var("TDC_BENCH_PRESET") {
                Ok(name) => {
                    let p = preset(&name, &[]);
                    let plant = SimPlant::from_preset(&p).expect("plant");
                    drive_role(&prefix, plant, p.drive_config());
                }
                Err(_) => drive_role(&prefix, Integrator::default(), rig_config(1)),
            }
            return;
        }
        _ => {}
    }
    // `cargo bench` passes --bench; a filter argument is not supported.
    let n = env_u64("TDC_BENCH_N", 200_000);
    let cycles = env_u64("TDC_BENCH_CYCLES", 200_000);
    println!(
        "iceoryx2 lockstep round trip: {n} exchanges each after {WARMUP} warm-up, in alternating \
         blocks of 10000, two processes per pair, spin {} µs then block, {} CPUs",
        spin().as_micros(),
        std::thread::available_parallelism().map_or(0, |c| c.get())
    );
    println!(
        "{:<44} {:>9} {:>9} {:>9} {:>9} {:>10}",
        "", "p50 µs", "p99 µs", "p99.9 µs", "mean µs", "max µs"
    );
    let RoundTrips {
        bare,
        service: svc,
        controller_heap: ctl_allocs,
        drive_heap: dev_allocs,
    } = round_trips(n);
    row("bare iceoryx2 ping-pong (the yardstick)", &bare);
    row("service: ControllerEnd <-> DeviceEnd::serve", &svc);
    println!(
        "service over bare: p50 {:+.1} %, p99 {:+.1} %, p99.9 {:+.1} %, mean {:+.1} %",
        (svc.p50 / bare.p50 - 1.0) * 100.0,
        (svc.p99 / bare.p99 - 1.0) * 100.0,
        (svc.p999 / bare.p999 - 1.0) * 100.0,
        (svc.mean / bare.mean - 1.0) * 100.0
    );
    println!(
        "heap per exchange, controller end (ControllerEnd::exchange): {}",
        per(ctl_allocs, n)
    );
    if let Some((a, f, c)) = dev_allocs {
        println!(
            "heap per command, drive end (DeviceEnd::serve + DriveServer): {}",
            per((a, f), c)
        );
    }

    // Throughput on the 3-DOF arm.
    let name = if config::EMBEDDED.iter().any(|(n, _)| *n == "faraman-at2") {
        "faraman-at2"
    } else {
        "jtm10"
    };
    let p = preset(name, &[]);
    println!();
    println!(
        "lockstep throughput, preset {name} ({} axes), {cycles} cycles after {WARMUP} warm-up:",
        p.axes()
    );
    let mut local = tdc_tests::in_process(&p);
    let (in_process, _) = throughput(&mut local, cycles);
    println!("  in-process (plant linked in)                 {in_process:>10.0} cycles/s");

    let prefix = format!("bench-tp-{}", std::process::id());
    let mut plant_sim = bins::Running::spawn(bins::plant_sim().args([
        "--preset",
        name,
        "--service-prefix",
        &prefix,
        "--spin-us",
        &spin().as_micros().to_string(),
    ]));
    plant_sim.wait_for_line("serving", Duration::from_secs(60));
    let config = IpcConfig {
        service_prefix: prefix,
        spin: spin(),
    };
    let end = ControllerEnd::open(&config, TIMEOUT, TIMEOUT).expect("controller end");
    end.wait_for_drive(|| true).expect("plant-sim");
    let mut remote = Controller::connect(&p, end).expect("handshake");
    let (ipc_rate, ctl_cycle_allocs) = throughput(&mut remote, cycles);
    drop(remote);
    plant_sim.signal(bins::SIGTERM);
    let (status, _, _) = plant_sim.finish();
    assert!(status.success(), "plant-sim: {status}");
    println!("  iceoryx2, plant-sim as a separate process    {ipc_rate:>10.0} cycles/s");
    println!(
        "  heap per cycle, controller (Controller::cycle over ControllerEnd): {}",
        per(ctl_cycle_allocs, cycles)
    );

    // The same with the drive's serve loop instrumented (this binary as the drive).
    let prefix = format!("bench-tp2-{}", std::process::id());
    let (child, out) = spawn_role("drive", &prefix, &[("TDC_BENCH_PRESET", name)]);
    let config = IpcConfig {
        service_prefix: prefix,
        spin: spin(),
    };
    let end = ControllerEnd::open(&config, TIMEOUT, TIMEOUT).expect("controller end");
    end.wait_for_drive(|| true).expect("drive");
    let mut remote = Controller::connect(&p, end).expect("handshake");
    let (rate2, _) = throughput(&mut remote, cycles);
    drop(remote);
    if let Some((a, f, c)) = finish_role(child, out) {
        println!(
            "  heap per cycle, drive (DeviceEnd::serve + DriveServer<SimPlant>): {} ({rate2:.0} cycles/s instrumented)",
            per((a, f), c)
        );
    }
}
