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
        .filter(|l| !l.starts_with('#'))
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
        ..Layout::default()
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
        &AtomicBool::new(false),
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
    let mut transitions = Vec::new();
    for msg in mcap::MessageStream::new(&bytes).expect("an MCAP file") {
        let msg = msg.expect("a valid message");
        if msg.channel.topic == "/tdc/supervisor" {
            let v: serde_json::Value = serde_json::from_slice(&msg.data).expect("JSON");
            transitions.push(format!("{} -> {}", v["from"], v["to"]));
            continue;
        }
        assert_eq!(msg.channel.topic, "/tdc/cycle");
        assert_eq!(msg.channel.message_encoding, "json");
        let v: serde_json::Value = serde_json::from_slice(&msg.data).expect("JSON");
        seqs.push(v["seq"].as_u64().expect("seq"));
        errors.push(v["joints"]["joint1"]["err"].as_f64().expect("err"));
    }
    assert_eq!(seqs.len() as u64, cycles);
    assert_eq!(gaps(&seqs, cycles), (0, 0));
    // The supervisor's transitions are on their own channel, in order.
    assert_eq!(
        transitions,
        [
            r#""disabled" -> "enabling""#,
            r#""enabling" -> "enabled""#,
            r#""enabled" -> "disabled""#
        ]
    );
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
        .filter(|l| !l.starts_with('#'))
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

mod failures {
    //! A recording that cannot be written ends the run at once and says so; the summary
    //! still says how the run ended; the two outputs may not be one file.

    use tdc_tests::bins;

    fn dir() -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("tdc-rec-fail-{}", std::process::id()));
        std::fs::create_dir_all(&d).expect("tmp");
        d
    }

    #[test]
    fn a_full_disk_ends_the_run_at_once_with_the_summary_written() {
        for mode in ["lockstep", "realtime"] {
            let summary = dir().join(format!("full-{mode}.json"));
            // 600 s of cycles into /dev/full: every write fails (ENOSPC).
            let out = bins::controller()
                .args([
                    "--mode",
                    mode,
                    "--duration-s",
                    "600",
                    "--record",
                    "/dev/full",
                ])
                .args(["--set", "runtime.allow_degraded=true"])
                .arg("--summary-json")
                .arg(&summary)
                .output()
                .expect("controller");
            let err = bins::plain(&String::from_utf8_lossy(&out.stderr));
            assert_eq!(out.status.code(), Some(1), "{mode}: an error\n{err}");
            assert!(
                err.contains("error: /dev/full: recording failed:"),
                "{mode}\n{err}"
            );
            let json = tdc_tests::summary_json(&summary);
            assert_eq!(json["ending"], "error", "{json}");
            assert!(
                json["recording"]["error"]
                    .as_str()
                    .is_some_and(|e| e.contains("No space left")),
                "{json}"
            );
            // Stopped within the first second of a 600 s run, not at its end.
            let cycles = json["cycles"].as_u64().expect("cycles");
            assert!(
                cycles < 1000,
                "{mode}: {cycles} cycles ran after the failure"
            );
        }
    }

    #[test]
    fn a_full_tmpfs_ends_the_run_at_once_with_the_rows_before_it_whole() {
        // A 256 KiB tmpfs in a private mount namespace (root; CI is): the recording
        // fills it within seconds of a 600 s run; the summary goes to a disk with room.
        for mode in ["lockstep", "realtime"] {
            let mnt = dir().join(format!("tmpfs-{mode}"));
            std::fs::create_dir_all(&mnt).expect("mount point");
            let summary = dir().join(format!("tmpfs-{mode}.json"));
            let copy = dir().join(format!("tmpfs-{mode}.csv"));
            let out = std::process::Command::new("unshare")
                .args(["--mount", "--propagation", "private", "sh", "-c"])
                .arg(
                    r#"mount -t tmpfs -o size=256k tmpfs "$1" || exit 99
                       "$2" --mode "$5" --duration-s 600 --record "$1/full.csv" \
                           --set runtime.allow_degraded=true --summary-json "$3"
                       rc=$?; cp "$1/full.csv" "$4"; exit $rc"#,
                )
                .arg("sh")
                .arg(&mnt)
                .arg(bins::bin("controller"))
                .arg(&summary)
                .arg(&copy)
                .arg(mode)
                .env("NO_COLOR", "1")
                .output()
                .expect("unshare (util-linux)");
            let err = bins::plain(&String::from_utf8_lossy(&out.stderr));
            assert_ne!(
                out.status.code(),
                Some(99),
                "mounting a tmpfs needs root and unshare -m\n{err}"
            );
            assert_eq!(out.status.code(), Some(1), "{mode}: an error\n{err}");
            assert!(err.contains("full.csv: recording failed:"), "{mode}\n{err}");
            let json = tdc_tests::summary_json(&summary);
            assert_eq!(json["ending"], "error", "{json}");
            assert!(
                json["recording"]["error"]
                    .as_str()
                    .is_some_and(|e| e.contains("No space left")),
                "{json}"
            );
            // What reached the disk: whole rows 1, 2, 3… (the last line may be cut where
            // the disk filled), and the run stopped soon after: in real time within a
            // second of cycles of the rows kept; in lockstep (300k cycles/s) at the
            // writer's next flush, 100 ms on, long before the 600 s (600k cycles) end.
            let text = String::from_utf8_lossy(&std::fs::read(&copy).expect("copy")).into_owned();
            let lines: Vec<&str> = text
                .lines()
                .skip(1)
                .filter(|l| !l.starts_with('#'))
                .collect();
            let width = text.lines().next().expect("header").split(',').count();
            let whole: Vec<&str> = lines[..lines.len() - 1].to_vec();
            assert!(whole.len() > 500, "{mode}: {} rows kept", whole.len());
            for (i, row) in whole.iter().enumerate() {
                let f: Vec<&str> = row.split(',').collect();
                assert_eq!(f.len(), width, "{mode}: row {} cut: {row}", i + 1);
                assert_eq!(f[0].parse::<usize>().ok(), Some(i + 1), "{mode}: in order");
            }
            // The summary counts the whole rows on the disk, not those handed to the
            // writer.
            let last_whole = text.ends_with('\n');
            let on_disk = whole.len() as u64 + u64::from(last_whole);
            assert_eq!(json["recording"]["rows"], on_disk, "{mode}");
            let cycles = json["cycles"].as_u64().expect("cycles");
            let bound = match mode {
                "realtime" => whole.len() as u64 + 1000,
                _ => 100_000,
            };
            assert!(
                cycles < bound,
                "{mode}: {cycles} cycles ran, {} rows kept",
                whole.len()
            );
        }
    }

    #[test]
    fn a_recording_to_dev_null_is_a_complete_run_and_one_to_a_fifo_is_refused_at_once() {
        let summary = dir().join("null.json");
        let out = bins::controller()
            .args(["--duration-s", "2", "--record", "/dev/null"])
            .arg("--summary-json")
            .arg(&summary)
            .output()
            .expect("controller");
        let err = bins::plain(&String::from_utf8_lossy(&out.stderr));
        assert_eq!(out.status.code(), Some(0), "{err}");
        assert_eq!(tdc_tests::summary_json(&summary)["ending"], "completed");
        // A FIFO nobody reads: refused at once (the open would block past SIGTERM).
        let fifo = dir().join("record.fifo");
        let _ = std::fs::remove_file(&fifo);
        let made = std::process::Command::new("mkfifo").arg(&fifo).status();
        assert!(made.expect("mkfifo").success());
        for flag in ["--record", "--summary-json", "--config"] {
            let mut cmd = bins::controller();
            cmd.arg(flag).arg(&fifo);
            let (code, err) = tdc_tests::bins::output_within(&mut cmd, 20);
            assert_eq!(code, Some(1), "{flag}: {err}");
            assert!(
                err.contains(&format!("{}: a FIFO, not a regular file", fifo.display())),
                "{flag}: {err}"
            );
        }
        std::fs::remove_file(&fifo).expect("rm fifo");
    }

    #[test]
    fn the_recording_and_the_summary_may_not_be_one_file() {
        let path = dir().join("same.csv");
        let other = dir().join(".").join("same.csv");
        let out = bins::controller()
            .arg("--record")
            .arg(&path)
            .arg("--summary-json")
            .arg(&other)
            .output()
            .expect("controller");
        let err = bins::plain(&String::from_utf8_lossy(&out.stderr));
        assert!(!out.status.success());
        assert!(err.contains("are the same file"), "{err}");
        assert!(out.stdout.is_empty(), "nothing ran");
    }

    #[test]
    fn an_unwritable_summary_is_refused_before_the_run() {
        let out = bins::controller()
            .args(["--summary-json", "/nonexistent-dir/summary.json"])
            .output()
            .expect("controller");
        let err = bins::plain(&String::from_utf8_lossy(&out.stderr));
        assert_eq!(out.status.code(), Some(1));
        assert!(
            err.contains("--summary-json /nonexistent-dir/summary.json: cannot create"),
            "{err}"
        );
        assert!(out.stdout.is_empty(), "nothing ran");
    }

    /// Records a 60 s real-time run to `path` and kills it (SIGKILL) 2.5 s after its
    /// handshake; returns how long after the handshake it was killed, ms.
    fn record_and_kill(path: &std::path::Path) -> u64 {
        let mut run = bins::Running::spawn(
            bins::controller()
                .args(["--mode", "realtime", "--duration-s", "60"])
                .args([
                    "--set",
                    "runtime.allow_degraded=true",
                    "--set",
                    "runtime.watchdog_ms=0",
                ])
                .arg("--record")
                .arg(path),
        );
        run.wait_for_line("session agreed", std::time::Duration::from_secs(30));
        let agreed = std::time::Instant::now();
        std::thread::sleep(std::time::Duration::from_millis(2500));
        let elapsed_ms = agreed.elapsed().as_millis() as u64;
        run.signal(bins::SIGKILL);
        let (status, _, _) = run.finish();
        assert!(!status.success(), "killed");
        elapsed_ms
    }

    #[test]
    fn a_killed_run_keeps_all_but_the_last_chunk_of_its_mcap() {
        let path = dir().join("killed.mcap");
        let elapsed_ms = record_and_kill(&path);
        let bytes = std::fs::read(&path).expect("recording");
        // No summary section, no end magic: a reader streams the closed chunks.
        let stream = mcap::MessageStream::new_with_options(
            &bytes,
            mcap::read::Options::IgnoreEndMagic.into(),
        )
        .expect("an MCAP file");
        let mut cycles = Vec::new();
        let mut transitions = 0;
        for msg in stream {
            let Ok(msg) = msg else { break };
            let v: serde_json::Value = serde_json::from_slice(&msg.data).expect("whole JSON");
            if msg.channel.topic == "/tdc/supervisor" {
                transitions += 1;
                continue;
            }
            assert_eq!(v["seq"].as_u64(), Some(cycles.len() as u64 + 1), "in order");
            cycles.push(v["cycle"].as_u64().expect("cycle"));
        }
        let last = *cycles.last().expect("messages were written");
        assert_eq!(
            transitions, 2,
            "disabled -> enabling -> enabled, then killed"
        );
        // Chunks close every 100 ms: what is lost is the open one, plus the loop's
        // start-up after the handshake line.
        assert!(
            last + 100 + 250 >= elapsed_ms,
            "last kept cycle {last}, killed {elapsed_ms} ms after the handshake"
        );
    }

    #[test]
    fn a_killed_run_keeps_all_but_the_last_tenth_of_a_second_of_its_csv() {
        let path = dir().join("killed.csv");
        let elapsed_ms = record_and_kill(&path);
        let text = std::fs::read_to_string(&path).expect("recording");
        let rows: Vec<&str> = text
            .lines()
            .skip(1)
            .filter(|l| !l.starts_with('#'))
            .collect();
        let last = rows.last().expect("rows were written");
        // Every row is whole and in order: 1, 2, 3… up to the last one written.
        let seqs: Vec<u64> = rows
            .iter()
            .filter_map(|r| r.split(',').next()?.parse().ok())
            .collect();
        assert_eq!(seqs.len(), rows.len(), "a partial row: {last}");
        assert!(seqs.iter().enumerate().all(|(i, &s)| s == i as u64 + 1));
        // The `cycle` column is the period index on the wall clock (it jumps over
        // skipped periods): the last one kept is within the flush period (100 ms) of the
        // kill, plus the loop's start-up after the handshake line (real-time set-up).
        let last_cycle: u64 = last
            .split(',')
            .nth(1)
            .and_then(|c| c.parse().ok())
            .expect("cycle");
        assert!(
            last_cycle + 100 + 250 >= elapsed_ms,
            "last kept cycle {last_cycle}, killed {elapsed_ms} ms after the handshake"
        );
    }
}

mod envelope {
    //! The motion envelope with the real binary: a trip that leaves the feedback
    //! trustworthy ends in a controlled stop (the reference decelerates to rest within
    //! the axis' acceleration limit while the law tracks it, then the drive is
    //! disabled), recorded cycle by cycle; the summary names the limit, axis, value and
    //! cycle.

    use tdc_tests::bins;

    #[test]
    fn a_following_error_trip_ends_in_a_controlled_stop_within_the_limits() {
        let dir = std::env::temp_dir().join(format!("tdc-envelope-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp");
        let record = dir.join("trip.csv");
        let summary = dir.join("trip.json");
        // TDC's error peaks at 0.01 rad early in the run: a 0.005 rad bound trips.
        let out = bins::controller()
            .args([
                "--law",
                "tdc",
                "--set",
                "controller.joint.0.following_error_max=0.005",
            ])
            .args(["--set", "controller.joint.0.acceleration_max=2.0"])
            .arg("--record")
            .arg(&record)
            .arg("--summary-json")
            .arg(&summary)
            .output()
            .expect("controller");
        let err = bins::plain(&String::from_utf8_lossy(&out.stderr));
        assert_eq!(out.status.code(), Some(2), "a fault\n{err}");
        assert!(
            err.contains("envelope: axis 0 following_error_max:")
                && err.contains("controlled stop, at rest, drive disabled"),
            "{err}"
        );
        let json = tdc_tests::summary_json(&summary);
        assert_eq!(json["ending"], "fault");
        let trip = &json["trip"];
        assert_eq!(trip["limit"], "following_error_max", "{json}");
        assert_eq!(trip["axis_name"], "joint1");
        assert_eq!(trip["bound"], 0.005);
        assert!(trip["value"].as_f64().expect("value").abs() > 0.005);
        assert_eq!(trip["reaction"], "controlled stop");
        let cycle = trip["cycle"].as_u64().expect("cycle");
        // The recording: the reference after the trip decelerates at most at 2 rad/s²,
        // its velocity (from successive positions) never jumps and ends at rest, and the
        // run ends once it has been at rest for 0.1 s.
        let text = std::fs::read_to_string(&record).expect("recording");
        let rows: Vec<(u64, f64)> = text
            .lines()
            .skip(1)
            .filter(|l| !l.starts_with('#'))
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                (f[1].parse().expect("cycle"), f[3].parse().expect("ref"))
            })
            .collect();
        let k = rows
            .iter()
            .position(|r| r.0 == cycle)
            .expect("trip cycle recorded");
        let vel: Vec<f64> = rows.windows(2).map(|w| (w[1].1 - w[0].1) / 1e-3).collect();
        let v_trip = vel[k.saturating_sub(1)];
        for w in vel[k.saturating_sub(1)..].windows(2) {
            assert!(
                (w[1] - w[0]).abs() <= 2.0 * 1e-3 + 1e-9,
                "the stop reference changes speed by {} in one period",
                w[1] - w[0]
            );
        }
        assert!(vel.last().expect("v").abs() < 1e-9, "at rest at the end");
        let stop_s = (rows.len() - 1 - k) as f64 * 1e-3;
        let expected = v_trip.abs() / 2.0 + 0.1;
        assert!(
            (stop_s - expected).abs() < 0.01,
            "stopped after {stop_s} s, expected {expected} s"
        );
    }

    #[test]
    fn soft_limits_that_the_trajectory_would_leave_are_refused_at_start() {
        let out = bins::controller()
            .args(["--set", "controller.joint.0.position_max=0.1"])
            .output()
            .expect("controller");
        let err = bins::plain(&String::from_utf8_lossy(&out.stderr));
        assert_eq!(out.status.code(), Some(1));
        assert!(
            err.contains("key `controller.joint[0].position_max` = 0.1: the trajectory moves over"),
            "{err}"
        );
        let out = bins::controller()
            .args(["--set", "controller.joint.0.velocity_max=0.1"])
            .output()
            .expect("controller");
        let err = bins::plain(&String::from_utf8_lossy(&out.stderr));
        assert!(
            err.contains("key `controller.joint[0].velocity_max` = 0.1: the trajectory needs"),
            "{err}"
        );
    }
}

#[test]
fn an_mcap_file_of_the_controller_carries_epoch_times_its_metadata_and_its_preset() {
    let path = tmp("meta.mcap");
    let out = tdc_tests::bins::controller()
        .args(["--duration-s", "2", "--set", "controller.joint.0.mbar=0.5"])
        .arg("--record")
        .arg(&path)
        .output()
        .expect("controller");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&path).expect("mcap");
    // Metadata and attachment: records outside the chunks.
    let (mut meta, mut preset, mut compressed) = (None, None, Vec::new());
    for record in mcap::read::LinearReader::new(&bytes).expect("MCAP") {
        match record.expect("a record") {
            mcap::records::Record::Metadata(m) if m.name == "tdc" => meta = Some(m.metadata),
            mcap::records::Record::Attachment { header, data, .. } => {
                assert_eq!(header.media_type, "application/toml");
                preset = Some(String::from_utf8(data.into_owned()).expect("UTF-8"));
            }
            mcap::records::Record::Chunk { header, .. } => compressed.push(header.compression),
            _ => {}
        }
    }
    let meta = meta.expect("a tdc metadata record");
    assert_eq!(meta["preset"], "pendulum");
    // The command line's overrides, its own flags (--duration-s) among them.
    assert_eq!(
        meta["overrides"],
        "controller.duration_s=2.0 controller.joint.0.mbar=0.5"
    );
    assert_eq!(meta["law"], "tdcge");
    assert!(meta["commit"].len() >= 7, "{meta:?}");
    assert_eq!(meta["digest"].len(), 16);
    // The attachment is the effective preset: it loads, with the override in it.
    let preset = preset.expect("preset.toml attached");
    let source = config::Source {
        label: "preset.toml".into(),
        text: preset,
    };
    let loaded = config::load(&source, &[]).expect("the attached preset loads");
    assert_eq!(loaded.controller.joint[0].mbar, 0.5);
    assert!(
        !compressed.is_empty() && compressed.iter().all(|c| c == "zstd"),
        "{compressed:?}"
    );
    // Log times on the epoch: one offset (the wall clock at t = 0) for every message.
    let mut offsets = std::collections::BTreeSet::new();
    for msg in mcap::MessageStream::new(&bytes).expect("MCAP") {
        let msg = msg.expect("a message");
        if msg.channel.topic != "/tdc/cycle" {
            continue;
        }
        let v: serde_json::Value = serde_json::from_slice(&msg.data).expect("JSON");
        let t_ns = (v["t_s"].as_f64().expect("t_s") * 1e9).round() as u64;
        offsets.insert(msg.log_time - t_ns);
        // Every field the schema requires, of its type, and each joint's too.
        let schema = msg.channel.schema.as_ref().expect("a schema");
        assert_eq!(schema.encoding, "jsonschema");
        let schema: serde_json::Value = serde_json::from_slice(&schema.data).expect("JSON");
        for key in schema["required"].as_array().expect("required") {
            let key = key.as_str().expect("a key");
            let kind = schema["properties"][key]["type"].as_str().expect("typed");
            let ok = match kind {
                "integer" => v[key].is_u64(),
                "number" => v[key].is_number(),
                "string" => v[key].is_string(),
                "array" => v[key].is_array(),
                "object" => v[key].is_object(),
                other => panic!("type {other}"),
            };
            assert!(ok, "{key}: {} is not {kind}", v[key]);
            assert!(
                schema["properties"][key]["description"].is_string() || kind == "object",
                "{key} has no description (unit)"
            );
        }
        let joint = &schema["properties"]["joints"]["properties"]["joint1"];
        for key in joint["required"].as_array().expect("joint fields") {
            let key = key.as_str().expect("key");
            assert!(v["joints"]["joint1"][key].is_number(), "joint1.{key}");
            let unit = joint["properties"][key]["description"]
                .as_str()
                .expect("described");
            assert!(
                unit.contains("rad") || unit.contains("N·m"),
                "{key}: {unit}"
            );
        }
        assert_eq!(
            v["counts"].as_array().map(Vec::len),
            Some(1),
            "one axis's counts"
        );
        assert_eq!(v["faults"], 0);
    }
    assert_eq!(offsets.len(), 1, "one epoch offset");
    let epoch = *offsets.first().expect("messages");
    assert!(epoch > 1_577_836_800_000_000_000, "after 2020: {epoch}");
}

/// A drive that answers `ENABLING` forever, past the agreed time (a drive that ignores
/// it): the controller's own bound ends the wait.
struct EnablingForever<B>(B);

impl<B: hal::DriveBackend> hal::DriveBackend for EnablingForever<B> {
    fn open_session(
        &mut self,
        request: &hal::SessionRequest,
    ) -> Result<hal::SessionReply, hal::HalError> {
        self.0.open_session(request)
    }
    fn exchange(
        &mut self,
        command: &hal::DriveCommand,
    ) -> Result<hal::DriveFeedback, hal::HalError> {
        let mut fb = self.0.exchange(command)?;
        fb.status = (hal::Status::SAFE_OUTPUT | hal::Status::ENABLING).bits();
        fb.fault = 0;
        Ok(fb)
    }
    fn peer(&self) -> &str {
        self.0.peer()
    }
}

#[test]
fn a_drive_enabling_past_the_agreed_time_is_a_fault_of_the_controllers_own() {
    use controller::Controller;
    use controller::supervisor::{Cause, State};
    let p = preset("jtm10", &["drive.enable_timeout_ms=20"]);
    let server = plant_sim::SimPlant::server(&p, None).expect("simulated drive");
    let mut ctl = Controller::connect(&p, EnablingForever(hal::InProcess::new(server)))
        .unwrap_or_else(|e| panic!("{e}"));
    let mut waited = 0;
    let error = loop {
        match ctl.cycle(&controller::NoClock) {
            Ok(rec) => {
                assert_eq!(rec.state, State::Enabling);
                waited += 1;
            }
            Err(e) => break e,
        }
    };
    // 20 periods agreed, one more of grace, then the fault at the next answer.
    assert_eq!(waited, 21, "{error}");
    assert!(
        matches!(error, controller::RunError::NotEnabled { cycle: 21 }),
        "{error}"
    );
    assert_eq!(ctl.supervisor().state(), State::Faulted);
    assert!(
        matches!(
            ctl.supervisor().latched(),
            Some(Cause::EnableTimeout { periods: 22 })
        ),
        "{:?}",
        ctl.supervisor().latched()
    );
    assert_eq!(
        ctl.stats().cycles_run,
        0,
        "nothing applied, nothing tracked"
    );
}

/// A drive that asks for its commands at `phase` on the monotonic grid, as an EtherCAT
/// drive with distributed clocks does, and notes when each command came.
struct Phased<B> {
    inner: B,
    phase: u64,
    arrivals: Vec<u64>,
}

impl<B: hal::DriveBackend> hal::DriveBackend for Phased<B> {
    fn open_session(
        &mut self,
        request: &hal::SessionRequest,
    ) -> Result<hal::SessionReply, hal::HalError> {
        let mut reply = self.inner.open_session(request)?;
        reply.grid_phase_ns = self.phase;
        Ok(reply)
    }
    fn exchange(
        &mut self,
        command: &hal::DriveCommand,
    ) -> Result<hal::DriveFeedback, hal::HalError> {
        self.arrivals.push(runtime::monotonic_ns());
        self.inner.exchange(command)
    }
    fn peer(&self) -> &str {
        self.inner.peer()
    }
}

#[test]
fn real_time_deadlines_fall_on_the_grid_phase_the_drive_asked_for() {
    use controller::Controller;
    const P: u64 = 1_000_000;
    let p = preset("jtm10", &[]);
    // Three phases a third of a period apart: a loop that ignored them would land near
    // all three by chance once in about a hundred runs.
    for phase in [150_000, 500_000, 850_000] {
        let server = plant_sim::SimPlant::server(&p, None).expect("simulated drive");
        let drive = Phased {
            inner: hal::InProcess::new(server),
            phase,
            arrivals: Vec::with_capacity(400),
        };
        let mut ctl = Controller::connect(&p, drive).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(ctl.grid_phase_ns(), Some(phase));
        let mut timing = TimingStats::default();
        let ending = runtime::run(
            &mut ctl,
            300,
            Pacing::Realtime {
                period_ns: P,
                overrun: OverrunPolicy::Skip,
            },
            None,
            &AtomicBool::new(false),
            &AtomicBool::new(false),
            &mut timing,
        );
        assert!(matches!(ending, Ending::Completed), "{ending:?}");
        // How long after its grid point each command came: the wake-up's latency and
        // the law's computation, a small part of the period on most cycles.
        let mut after: Vec<u64> = ctl
            .backend()
            .arrivals
            .iter()
            .map(|t| (t + P - phase) % P)
            .collect();
        after.sort_unstable();
        let median = after[after.len() / 2];
        assert!(
            median < P / 4,
            "phase {phase}: the median command came {median} ns after its grid point"
        );
    }
}
