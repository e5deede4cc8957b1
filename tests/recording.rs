//! The recorder loses nothing without saying so: a file read back holds every cycle
//! exactly once, or the loss is counted to the record.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use controller::recorder::{Layout, Overflow, Recorder};
use controller::runtime::{self, Ending, OverrunPolicy, Pacing};
use controller::timing::TimingStats;
use tdc_tests::{in_process, preset};

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tdc-recording-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    dir.join(name)
}

/// Sequence numbers of a CSV recording, in file order.
fn csv_seqs(path: &Path) -> Vec<u64> {
    let text = std::fs::read_to_string(path).expect("recording");
    let mut lines = text.lines();
    assert!(lines.next().expect("header").starts_with("seq,cycle,t_s,"));
    lines
        .map(|l| {
            l.split(',')
                .next()
                .and_then(|s| s.parse().ok())
                .expect("seq")
        })
        .collect()
}

/// (missing, duplicated or out of order) against 1..=n.
fn gaps(seqs: &[u64], n: u64) -> (u64, u64) {
    let mut seen = vec![0u8; n as usize + 1];
    let mut disorder = 0;
    for w in seqs.windows(2) {
        if w[1] <= w[0] {
            disorder += 1;
        }
    }
    for &s in seqs {
        seen[s as usize] += 1;
    }
    let missing = seen[1..].iter().filter(|&&c| c == 0).count() as u64;
    let dup = seen[1..].iter().filter(|&&c| c > 1).count() as u64;
    (missing, dup + disorder)
}

fn run(
    path: &Path,
    cycles: u64,
    pacing: Pacing,
    capacity: usize,
    overflow: Overflow,
) -> (u64, u64, TimingStats) {
    let p = preset("pendulum", &[]);
    let mut ctl = in_process(&p);
    let layout = Layout {
        axis_names: vec!["joint1".into()],
        timing: matches!(pacing, Pacing::Realtime { .. }),
    };
    let (mut sink, recorder) = Recorder::start(path, layout, capacity, overflow).expect("recorder");
    let stop = AtomicBool::new(false);
    let mut timing = TimingStats::default();
    let ending = runtime::run(
        &mut ctl,
        cycles,
        pacing,
        Some(&mut sink),
        &stop,
        &mut timing,
    );
    assert_eq!(ending, Ending::Completed);
    let lost = sink.lost();
    drop(sink);
    let rows = recorder.finish().expect("writer").rows;
    (rows, lost, timing)
}

#[test]
fn a_realtime_recording_holds_every_cycle_once() {
    let path = tmp("rt.csv");
    let cycles = 4000;
    let pacing = Pacing::Realtime {
        period_ns: 1_000_000,
        overrun: OverrunPolicy::Skip,
    };
    let (rows, lost, timing) = run(&path, cycles, pacing, 1 << 16, Overflow::DropAndCount);
    let seqs = csv_seqs(&path);
    assert_eq!(seqs.len() as u64, rows);
    assert_eq!(rows + lost, cycles);
    assert_eq!(timing.cycles, cycles);
    let (missing, disorder) = gaps(&seqs, cycles);
    assert_eq!(
        missing, lost,
        "every missing cycle is one the recorder counted"
    );
    assert_eq!(disorder, 0);
}

#[test]
fn an_overflowing_queue_counts_exactly_what_it_dropped() {
    // A 16-record queue against a lockstep loop (tens of thousands of cycles a second)
    // and a writer that naps when idle: records are dropped, and each one is counted.
    let path = tmp("overflow.csv");
    let cycles = 50_000;
    let (rows, lost, _) = run(&path, cycles, Pacing::Lockstep, 16, Overflow::DropAndCount);
    let seqs = csv_seqs(&path);
    assert!(lost > 0, "the queue never filled");
    assert_eq!(rows + lost, cycles);
    let (missing, disorder) = gaps(&seqs, cycles);
    assert_eq!(missing, lost);
    assert_eq!(disorder, 0);
}

#[test]
fn waiting_on_a_full_queue_loses_nothing() {
    let path = tmp("wait.csv");
    let cycles = 50_000;
    let (rows, lost, _) = run(&path, cycles, Pacing::Lockstep, 16, Overflow::Wait);
    assert_eq!((rows, lost), (cycles, 0));
    assert_eq!(gaps(&csv_seqs(&path), cycles), (0, 0));
}

#[test]
fn an_mcap_recording_reads_back_with_the_same_numbers_as_the_csv() {
    let (csv, mcap_path) = (tmp("same.csv"), tmp("same.mcap"));
    let cycles = 3000;
    run(&csv, cycles, Pacing::Lockstep, 1 << 12, Overflow::Wait);
    run(
        &mcap_path,
        cycles,
        Pacing::Lockstep,
        1 << 12,
        Overflow::Wait,
    );
    let bytes = std::fs::read(&mcap_path).expect("mcap");
    let mut seqs = Vec::new();
    let mut errors = Vec::new();
    for msg in mcap::MessageStream::new(&bytes).expect("an MCAP file") {
        let msg = msg.expect("a valid message");
        assert_eq!(msg.channel.topic, "/tdc/cycle");
        assert_eq!(msg.channel.message_encoding, "json");
        let v: serde_json::Value = serde_json::from_slice(&msg.data).expect("JSON");
        seqs.push(v["seq"].as_u64().expect("seq"));
        errors.push(v["joints"]["joint1"]["err"].as_f64().expect("err"));
    }
    assert_eq!(seqs.len() as u64, cycles);
    assert_eq!(gaps(&seqs, cycles), (0, 0));
    // The CSV of the same (deterministic) run has the same errors, bit for bit.
    let text = std::fs::read_to_string(&csv).expect("csv");
    let header: Vec<&str> = text.lines().next().expect("header").split(',').collect();
    let col = header
        .iter()
        .position(|h| *h == "joint1_err")
        .expect("err column");
    let csv_errors: Vec<f64> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(col).expect("field").parse().expect("f64"))
        .collect();
    assert_eq!(csv_errors.len(), errors.len());
    let differ = csv_errors
        .iter()
        .zip(&errors)
        .filter(|(a, b)| a != b)
        .count();
    assert_eq!(
        differ,
        0,
        "{differ} of {} errors differ between CSV and MCAP",
        errors.len()
    );
}
