//! Over the iceoryx2 path our code allocates nothing: per exchange the controller end
//! and per command the drive end make exactly the heap calls of one bare iceoryx2
//! `loan_uninit` + `send` (iceoryx2 0.10 allocates a reference-counted block per loaned
//! sample), measured here on a bare publisher as the yardstick. A per-thread counting
//! allocator, armed on each end's own thread.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use hal::ipc::{Pacing, ServeSettings};
use hal::message::FLAG_ENABLE;
use hal::{CommandMode, DriveBackend, DriveCommand, DriveDevice};
use iceoryx2::prelude::*;
use tdc_tests::counting::{self, Counting, count};
use tdc_tests::rig::{DriveThread, Integrator, IpcRig, Rig, unique_prefix};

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
    let mut rig = IpcRig::new("alloc-controller", 1);
    rig.backend()
        .exchange(&DriveCommand::sync(0, CommandMode::Torque, 1))
        .expect("sync");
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
    advances: u64,
    from: u64,
    to: u64,
    calls: Arc<AtomicU64>,
}

impl DriveDevice for Counted {
    fn axes(&self) -> usize {
        self.inner.axes()
    }
    fn mode(&self) -> CommandMode {
        self.inner.mode()
    }
    fn advance(&mut self, output: &[f64], dt_s: f64) -> bool {
        self.advances += 1;
        if self.advances == self.from {
            counting::arm();
        }
        if self.advances == self.to {
            let (allocs, frees) = counting::disarm();
            self.calls.store(allocs + frees, Ordering::Relaxed);
        }
        self.inner.advance(output, dt_s)
    }
    fn sample(&mut self, counts: &mut [u32]) {
        self.inner.sample(counts);
    }
}

#[test]
fn the_drive_end_allocates_only_inside_iceoryx2_send() {
    let per_send = bare_send_heap_calls("drive");
    let config = hal::ipc::IpcConfig::new(&unique_prefix("alloc-drive"));
    let calls = Arc::new(AtomicU64::new(u64::MAX));
    let device = Counted {
        inner: Integrator::new(1),
        advances: 0,
        from: WARMUP,
        to: WARMUP + N,
        calls: Arc::clone(&calls),
    };
    let drive = DriveThread::start(&config, device, ServeSettings::new(Pacing::Lockstep, None));
    let timeout = std::time::Duration::from_secs(10);
    let mut end =
        hal::ipc::ControllerEnd::open(&config, 1, timeout, timeout).expect("controller end");
    end.wait_for_drive(|| true).expect("drive");
    end.exchange(&DriveCommand::sync(0, CommandMode::Torque, 1))
        .expect("sync");
    for seq in 1..=WARMUP + N + 1 {
        end.exchange(&enabled(seq)).expect("exchange");
    }
    drop(end);
    drive.stop();
    // From the `from`-th command's advance to the `to`-th's: N whole serve-loop turns.
    assert_eq!(calls.load(Ordering::Relaxed), N * per_send);
}
