//! Over the iceoryx2 path our code allocates nothing: per exchange the controller end
//! and per command the drive end make exactly the heap calls of one bare iceoryx2
//! `loan_uninit` + `send` (iceoryx2 0.10 allocates a reference-counted block per loaned
//! sample), measured here on a bare publisher as the yardstick. A per-thread counting
//! allocator, armed on each end's own thread.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use hal::conformance::Rig;
use hal::ipc::Pacing;
use hal::message::FLAG_ENABLE;
use hal::{CommandMode, DriveBackend, DriveCommand, DriveDevice};
use iceoryx2::prelude::*;
use tdc_tests::counting::{self, Counting, count};
use tdc_tests::rig::{DriveThread, Integrator, IpcRig, unique_prefix};

#[global_allocator]
static GLOBAL: Counting = Counting;

const WARMUP: u64 = 1_000;
const N: u64 = 5_000;

/// Heap calls of one bare iceoryx2 send of a `DriveCommand`.
fn bare_send_heap_calls(test: &str) -> u64 {
    let mut config = iceoryx2::config::Config::default();
    config.global.prefix =
        FileName::new(format!("tdc_{}_", unique_prefix(&format!("bare-{test}"))).as_bytes())
            .expect("prefix");
    let node = NodeBuilder::new()
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .expect("node");
    let service = node
        .service_builder(&ServiceName::new("bare/command").expect("name"))
        .publish_subscribe::<DriveCommand>()
        .max_publishers(1)
        .max_subscribers(1)
        .history_size(0)
        .open_or_create()
        .expect("service");
    let publisher = service
        .publisher_builder()
        .max_loaned_samples(1)
        .create()
        .expect("publisher");
    let c = DriveCommand::zeroed(1, 0, CommandMode::Torque, 1);
    let send = || {
        publisher
            .loan_uninit()
            .expect("loan")
            .write_payload(c)
            .send()
            .expect("send");
    };
    for _ in 0..WARMUP {
        send();
    }
    let (calls, ()) = count(|| {
        for _ in 0..N {
            send();
        }
    });
    drop((publisher, service, node));
    // SAFETY: the only node of this private domain is gone.
    let _ = unsafe { iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(&config) };
    assert_eq!(calls % N, 0, "{calls} heap calls in {N} sends");
    calls / N
}

fn enabled(seq: u64) -> DriveCommand {
    let mut c = DriveCommand::zeroed(seq, seq * 1_000_000, CommandMode::Torque, 1);
    c.flags = FLAG_ENABLE;
    c.value[0] = 1.0;
    c
}

#[test]
fn the_controller_end_allocates_only_inside_iceoryx2_send() {
    let per_send = bare_send_heap_calls("controller");
    let mut rig = IpcRig::new("alloc-controller", Integrator::default, 1, Pacing::Lockstep);
    let request = hal::conformance::request(&rig, 1);
    rig.backend().open_session(&request).expect("handshake");
    for seq in 1..=WARMUP {
        rig.backend().exchange(&enabled(seq)).expect("warm-up");
    }
    let (calls, ()) = count(|| {
        for seq in WARMUP + 1..=WARMUP + N {
            rig.backend().exchange(&enabled(seq)).expect("exchange");
        }
    });
    assert_eq!(calls, N * per_send, "{calls} heap calls in {N} exchanges");
}

/// Counts the serving thread's heap calls between its `from`-th and `to`-th command.
#[derive(Debug)]
struct Counted {
    inner: Integrator,
    writes: u64,
    from: u64,
    to: u64,
    calls: Arc<AtomicU64>,
}

impl DriveDevice for Counted {
    fn configure(&mut self, config: &hal::DriveConfig) -> Result<(), hal::DeviceError> {
        self.inner.configure(config)
    }
    fn safe_stop(&mut self, reason: hal::Faults, at_ns: u64) {
        self.inner.safe_stop(reason, at_ns);
    }
    fn write(&mut self, output: &[f64], at_ns: u64) -> Result<hal::Written, hal::DeviceError> {
        self.writes += 1;
        if self.writes == self.from {
            counting::arm();
        }
        if self.writes == self.to {
            let (allocs, frees) = counting::disarm();
            self.calls.store(allocs + frees, Ordering::Relaxed);
        }
        self.inner.write(output, at_ns)
    }
    fn read(&mut self, counts: &mut [u32], at_ns: u64) -> Result<(), hal::DeviceError> {
        self.inner.read(counts, at_ns)
    }
}

/// The serve loop, in either pacing: N whole turns between two writes allocate only
/// what iceoryx2's send does.
fn drive_end_allocations(pacing: Pacing, name: &str) {
    let per_send = bare_send_heap_calls(name);
    let config = hal::ipc::IpcConfig::new(&unique_prefix(name));
    let calls = Arc::new(AtomicU64::new(u64::MAX));
    let device = Counted {
        inner: Integrator::default(),
        writes: 0,
        from: WARMUP,
        to: WARMUP + N,
        calls: Arc::clone(&calls),
    };
    let server = hal::DriveServer::new(
        device,
        hal::conformance::rig_config(1),
        hal::conformance::rig_identity(),
        Some(10_000_000_000),
    )
    .expect("server");
    let drive = DriveThread::start(&config, server, pacing);
    let timeout = std::time::Duration::from_secs(10);
    let mut end = hal::ipc::ControllerEnd::open(&config, timeout, timeout).expect("controller end");
    end.wait_for_drive(|| true).expect("drive");
    let request = hal::SessionRequest {
        session: 1,
        config: hal::conformance::rig_config(1),
        controller: hal::conformance::rig_identity(),
    };
    end.open_session(&request).expect("handshake");
    for seq in 1..=WARMUP + N + 1 {
        end.exchange(&enabled(seq)).expect("exchange");
    }
    drop(end);
    drive.stop();
    // From the `from`-th command's write to the `to`-th's: N whole serve-loop turns.
    assert_eq!(calls.load(Ordering::Relaxed), N * per_send, "{name}");
}

#[test]
fn the_drive_end_allocates_only_inside_iceoryx2_send() {
    drive_end_allocations(Pacing::Lockstep, "alloc-drive");
}

#[test]
fn the_realtime_drive_end_allocates_only_inside_iceoryx2_send() {
    drive_end_allocations(Pacing::Realtime, "alloc-drive-rt");
}
