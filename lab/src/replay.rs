//! `tdcctl replay REC.mcap [--set KEY=VALUE]…`: runs a law offline over a recording's
//! inputs, for re-tuning on hardware logs. A recording holds per cycle what the law was
//! given: the reference θd, θ̇d, θ̈d and the measured position θ(k) (and the drive's raw
//! counts of θ(k+1), from which the next θ is decoded here, as the controller does);
//! its attachment holds the effective preset, and `/tdc/parameters` the sets made
//! online. The replay starts from that preset, applies the given `--set` overrides on
//! top, applies the online sets at the cycles they were taken, restarts the law where a
//! session began (`seq` 1) and resynchronises it where periods were skipped, and steps
//! it cycle by cycle. Without overrides it must give the recorded commands bit for bit;
//! with them, what the re-tuned law would have commanded for the same motion (open
//! loop: the plant's answer to the new command is not known).
//!
//! It prints per joint the largest |Δu| against the recording and the chattering of
//! both (total variation of the command per second), and with `--out` writes a CSV of
//! both commands per cycle.

use std::io::Write as _;
use std::path::Path;

use crate::analysis;
use controller::law::{Reference, TdcLaw};
use hal::MAX_AXES;

/// One cycle's inputs and recorded output.
struct Row {
    seq: u64,
    cycle: u64,
    t_s: f64,
    reference: Reference,
    position: [f64; MAX_AXES],
    command: [f64; MAX_AXES],
    counts: [u32; MAX_AXES],
    /// The drive's status bits in the answer (`hal::Status`).
    status: u32,
}

fn f(v: &serde_json::Value, what: &str) -> Result<f64, String> {
    v.as_f64()
        .ok_or_else(|| format!("{what}: {v} is not a number"))
}

pub fn run(path: &Path, overrides: &[String], out: Option<&Path>) -> Result<u8, String> {
    let label = path.display().to_string();
    let bytes =
        config::input::read_bounded(path, config::input::MAX_BYTES).map_err(|e| e.to_string())?;
    let mut preset_text = None;
    // A recording cut short (the controller killed, the disk full) ends in a record cut
    // in two: it is replayed up to its last whole chunk, and the output says so.
    let mut cut: Option<String> = None;
    for record in mcap::read::LinearReader::new(&bytes).map_err(|e| format!("{label}: {e}"))? {
        let record = match record {
            Ok(r) => r,
            Err(e) => {
                cut = Some(e.to_string());
                break;
            }
        };
        if let mcap::records::Record::Attachment { header, data, .. } = record
            && header.name == "preset.toml"
        {
            preset_text = Some(
                String::from_utf8(data.into_owned())
                    .map_err(|_| format!("{label}: preset.toml is not UTF-8"))?,
            );
        }
    }
    let text = preset_text.ok_or_else(|| {
        format!("{label}: no preset.toml attached (a recording of this controller's, `--record FILE.mcap`, has one)")
    })?;
    let source = config::Source {
        label: format!("{label}:preset.toml"),
        text,
    };
    let mut tunable =
        config::tunable::Tunable::new(source, overrides.to_vec()).map_err(|e| e.to_string())?;
    let preset = *tunable.preset();
    let axes = preset.axes();
    let names: Vec<String> = (0..axes)
        .map(|i| preset.drive.axis[i].name().to_owned())
        .collect();
    // The cycles and the online sets, in file order: a set is written before the first
    // cycle it holds for (in a session, and between sessions after the ended one's last).
    let mut rows = Vec::new();
    // (rows before it, its cycle, the assignment)
    let mut sets: Vec<(usize, u64, String)> = Vec::new();
    for msg in mcap::MessageStream::new(&bytes).map_err(|e| format!("{label}: {e}"))? {
        let msg = match msg {
            Ok(m) => m,
            Err(e) => {
                cut.get_or_insert(e.to_string());
                break;
            }
        };
        let v: serde_json::Value = serde_json::from_slice(&msg.data)
            .map_err(|e| format!("{label}: {} message: {e}", msg.channel.topic))?;
        match msg.channel.topic.as_str() {
            "/tdc/cycle" => {
                let at = format!("{label}: cycle {}", v["cycle"]);
                let mut r = Row {
                    seq: v["seq"].as_u64().ok_or(format!("{at}: no seq"))?,
                    cycle: v["cycle"].as_u64().ok_or(format!("{at}: no cycle"))?,
                    t_s: f(&v["t_s"], &at)?,
                    reference: Reference::default(),
                    position: [0.0; MAX_AXES],
                    command: [0.0; MAX_AXES],
                    counts: [0; MAX_AXES],
                    status: v["status"]
                        .as_u64()
                        .and_then(|s| u32::try_from(s).ok())
                        .ok_or(format!("{at}: status missing or not a u32"))?,
                };
                for (i, name) in names.iter().enumerate() {
                    let j = &v["joints"][name];
                    if j["ref_vel"].is_null() {
                        return Err(format!(
                            "{at}: joint {name} has no ref_vel: recorded before replays were possible (record again)"
                        ));
                    }
                    r.reference.pos[i] = f(&j["ref"], &at)?;
                    r.reference.vel[i] = f(&j["ref_vel"], &at)?;
                    r.reference.acc[i] = f(&j["ref_acc"], &at)?;
                    r.position[i] = f(&j["pos"], &at)?;
                    r.command[i] = f(&j["cmd"], &at)?;
                    r.counts[i] = v["counts"][i]
                        .as_u64()
                        .and_then(|c| u32::try_from(c).ok())
                        .ok_or(format!("{at}: counts[{i}] missing or not a u32"))?;
                }
                rows.push(r);
            }
            "/tdc/parameters" => {
                let set = v["set"].as_str().unwrap_or("");
                // `key=value (was old)`: the assignment.
                let assignment = set.split(" (was ").next().unwrap_or(set).to_owned();
                sets.push((rows.len(), v["cycle"].as_u64().unwrap_or(0), assignment));
            }
            _ => {}
        }
    }
    if rows.is_empty() {
        let why = cut.map_or_else(String::new, |e| format!(" (the file is cut short: {e})"));
        return Err(format!("{label}: no /tdc/cycle messages{why}"));
    }
    let limit = std::array::from_fn(|i| preset.drive.axis[i].command_limit);
    let mut law = TdcLaw::new(&preset.controller, axes, limit);
    let mut decoder = [hal::encoder::EncoderDecoder::new(hal::EncoderSpec::linear(1.0)); MAX_AXES];
    // A key the replay overrides stays overridden: the recording's sets of it are
    // skipped (and counted).
    let key_of = |a: &str| -> String {
        a.split_once('=')
            .map_or(a, |(k, _)| k)
            .trim()
            .replace('[', ".")
            .replace(']', "")
    };
    let overridden: Vec<String> = overrides.iter().map(|o| key_of(o)).collect();
    let mut skipped_sets = 0usize;
    let mut next_set = 0;
    let mut replayed = Vec::with_capacity(rows.len());
    let (mut decoded, mut agreeing, mut lost_records) = (0u64, 0u64, 0u64);
    let mut position = [0.0; MAX_AXES];
    let mut last: Option<&Row> = None;
    let prime = |decoder: &mut [hal::encoder::EncoderDecoder; MAX_AXES], at: &[f64; MAX_AXES]| {
        for i in 0..axes {
            let spec = preset.drive.axis[i].encoder;
            decoder[i] = hal::encoder::EncoderDecoder::new(spec);
            decoder[i].decode(spec.raw_of(spec.counts_at(at[i])));
        }
    };
    for (k, r) in rows.iter().enumerate() {
        while next_set < sets.len() && sets[next_set].0 <= k {
            let (_, cycle, a) = &sets[next_set];
            next_set += 1;
            if overridden.contains(&key_of(a)) {
                skipped_sets += 1;
                continue;
            }
            let p = tunable
                .set(a)
                .map_err(|e| format!("{label}: the set at cycle {cycle}, {a:?}: {e}"))?;
            law.retune(&p.controller);
        }
        match last {
            // A session's first cycle: the law from rest, θ as measured at the start.
            _ if r.seq == 1 => {
                law.reset(&[0.0; MAX_AXES]);
                position = r.position;
                prime(&mut decoder, &r.position);
            }
            // Records lost in between (a real-time recorder's queue was full): the law
            // resynchronises from the recorded θ, and the gap is reported.
            Some(prev) if r.seq > prev.seq + 1 => {
                lost_records += r.seq - prev.seq - 1;
                law.resync();
                position = r.position;
                prime(&mut decoder, &r.position);
            }
            Some(prev) => {
                let waited = hal::Status::from_bits_retain(prev.status);
                if waited.contains(hal::Status::ENABLING) && !waited.contains(hal::Status::ENABLED)
                {
                    // The drive's enable was under way: nothing was applied, and the
                    // controller started its law from rest again, as here.
                    law.reset(&[0.0; MAX_AXES]);
                } else if r.cycle > prev.cycle + 1 {
                    // Consecutive records a cycle gap apart: periods skipped after an
                    // overrun.
                    law.resync();
                }
                decoded += 1;
                agreeing += u64::from(position[..axes] == r.position[..axes]);
            }
            None => {
                return Err(format!(
                    "{label}: the first record (cycle {}) is not a session's first (seq {}): a recording cut at its start",
                    r.cycle, r.seq
                ));
            }
        }
        let out = law.step(&r.reference, &position);
        replayed.push(out.command);
        // θ(k+1), from the answer's raw counts.
        for i in 0..axes {
            position[i] = decoder[i].decode(r.counts[i]);
        }
        last = Some(r);
    }
    let seconds = rows.len() as f64 * preset.controller.period_s;
    let identical = rows
        .iter()
        .zip(&replayed)
        .filter(|(r, u)| r.command[..axes] == u[..axes])
        .count();
    #[allow(clippy::print_stdout)]
    {
        println!(
            "{label}: {} cycles ({seconds:.3} s), {} sessions, {} online sets; law {} with {} override(s)",
            rows.len(),
            rows.iter().filter(|r| r.seq == 1).count(),
            sets.len(),
            tunable.get("controller.law").unwrap_or_default(),
            overrides.len()
        );
        if let Some(e) = &cut {
            println!("{label}: cut short ({e}): replayed up to its last whole chunk");
        }
        println!(
            "positions decoded from the raw counts agree with the recorded ones on {agreeing} of {decoded} cycles"
        );
        if lost_records > 0 {
            println!(
                "{lost_records} records missing from the recording (the law resynchronised after each gap)"
            );
        }
        if skipped_sets > 0 {
            println!("{skipped_sets} online sets of overridden keys skipped");
        }
        println!(
            "commands identical to the recording's on {identical} of {} cycles",
            rows.len()
        );
        for (i, name) in names.iter().enumerate() {
            let rec: Vec<f64> = rows.iter().map(|r| r.command[i]).collect();
            let rep: Vec<f64> = replayed.iter().map(|u| u[i]).collect();
            let max_du = rec
                .iter()
                .zip(&rep)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            println!(
                "{name}: max |Δu| {max_du:.6e}; chattering (total variation per s) recorded {:.6e}, replayed {:.6e}",
                analysis::chattering_per_s(&rec, preset.controller.period_s),
                analysis::chattering_per_s(&rep, preset.controller.period_s)
            );
        }
    }
    if let Some(out) = out {
        let file = std::fs::File::create(out).map_err(|e| format!("{}: {e}", out.display()))?;
        let mut w = std::io::BufWriter::new(file);
        let unit: String = preset
            .drive
            .mode
            .unit()
            .chars()
            .filter(char::is_ascii_alphanumeric)
            .collect();
        let unit = if unit.is_empty() {
            unit
        } else {
            format!("_{unit}")
        };
        let mut header = String::from("seq,cycle,t_s");
        for n in &names {
            header += &format!(",{n}_cmd_recorded{unit},{n}_cmd_replayed{unit}");
        }
        let write = |w: &mut std::io::BufWriter<std::fs::File>| -> std::io::Result<()> {
            writeln!(w, "{header}")?;
            for (r, u) in rows.iter().zip(&replayed) {
                write!(w, "{},{},{}", r.seq, r.cycle, r.t_s)?;
                for i in 0..axes {
                    write!(w, ",{},{}", r.command[i], u[i])?;
                }
                writeln!(w)?;
            }
            w.flush()
        };
        write(&mut w).map_err(|e| format!("{}: {e}", out.display()))?;
    }
    Ok(0)
}
