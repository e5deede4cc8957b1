//! The controller's state: `tdcctl status`, `tdcctl watch`, and the sample's JSON and
//! table line they and the Foxglove bridge print.

use std::time::{Duration, Instant};

use api::client::param;
use api::ipc::stream::StateMonitor;
use api::{ParamRequest, StateSample};
use hal::ipc::IpcConfig;
use hal::message::fixed_str;

use crate::Cli;

/// `tdcctl status`: the latest sample, and a serving controller's own status.
pub fn status(cli: &Cli, config: &IpcConfig, timeout_s: &f64) -> Result<u8, String> {
    if !(timeout_s.is_finite() && *timeout_s > 0.0 && *timeout_s <= 3600.0) {
        return Err(format!("--timeout-s {timeout_s}: must be in (0, 3600]"));
    }
    // Every monitor place held (idle watchers): a serving controller still answers
    // its status on the parameter service.
    let sample = match StateMonitor::open(config) {
        Ok(mut monitor) => monitor
            .latest(Duration::from_secs_f64(*timeout_s))
            .map_err(|e| e.to_string())?,
        Err(e) if api::client::served_joints(config).is_none() => return Err(e.to_string()),
        Err(_) => None,
    };
    match sample {
        Some(s) => {
            // A serving controller adds its preset, digest, uptime and faults.
            let served = param(config, ParamRequest::STATUS, "")
                .ok()
                .and_then(|r| serde_json::from_str::<serde_json::Value>(r.text()).ok());
            #[allow(clippy::print_stdout)]
            if cli.json {
                let mut v = json(&s, 0);
                if let (Some(serde_json::Value::Object(m)), Some(o)) = (served, v.as_object_mut()) {
                    for (k, x) in m {
                        // The sample's own fields (state, cycle) are newer.
                        o.entry(k).or_insert(x);
                    }
                }
                println!("{v}");
            } else {
                println!("{}", line(&s, 0));
                if let Some(v) = served {
                    println!(
                        "preset {} ({}) digest {} law {} sets {} uptime {:.1} s drive {}{}",
                        v["preset"].as_str().unwrap_or("?"),
                        v["source"].as_str().unwrap_or("?"),
                        v["digest"].as_str().unwrap_or("?"),
                        v["law"].as_str().unwrap_or("?"),
                        v["sets"],
                        v["uptime_s"].as_f64().unwrap_or(0.0),
                        v["drive"].as_str().unwrap_or("?"),
                        match v["latched"].as_str() {
                            Some(c) => format!(" latched: {c}"),
                            None => String::new(),
                        }
                    );
                }
            }
            Ok(0)
        }
        // No session runs (a fault ended it): a serving controller still
        // answers its status.
        None => match param(config, ParamRequest::STATUS, "") {
            Ok(r) => {
                #[allow(clippy::print_stdout)]
                if cli.json {
                    println!("{}", r.text());
                } else {
                    let v: serde_json::Value = serde_json::from_str(r.text()).unwrap_or_default();
                    let state = v["state"].as_str().unwrap_or("?");
                    let how = if matches!(state, "faulted" | "disabled") {
                        "no session runs"
                    } else {
                        "every state monitor place is held"
                    };
                    println!(
                        "{state} ({how}) at cycle {}: {}",
                        v["cycle"],
                        v["latched"].as_str().unwrap_or("")
                    );
                }
                Ok(0)
            }
            Err(_) => Err(format!(
                "no controller published its state on service prefix {} within \
                     {timeout_s} s",
                cli.service_prefix
            )),
        },
    }
}

/// `tdcctl watch`: the samples, paced, until `count` lines or `idle_s` without one.
pub fn watch(
    cli: &Cli,
    config: &IpcConfig,
    count: &u64,
    interval_ms: &u64,
    idle_s: &f64,
) -> Result<u8, String> {
    if !(idle_s.is_finite() && *idle_s > 0.0 && *idle_s <= 3600.0) {
        return Err(format!("--idle-s {idle_s}: must be in (0, 3600]"));
    }
    let mut monitor = StateMonitor::open(config).map_err(|e| e.to_string())?;
    let idle = Duration::from_secs_f64(*idle_s);
    let interval = Duration::from_millis(*interval_ms);
    let mut printed = 0u64;
    let mut last_seen = Instant::now();
    let mut any = false;
    loop {
        let sample = paced(&mut monitor, interval)?;
        match sample {
            Some(s) => {
                any = true;
                last_seen = Instant::now();
                if print(&s, monitor.lost(), cli.json).is_err() {
                    // The reader has gone (a closed pipe): a quiet end.
                    return Ok(0);
                }
                printed += 1;
                if *count > 0 && printed >= *count {
                    return Ok(0);
                }
            }
            None if last_seen.elapsed() >= idle => {
                return if any {
                    Ok(0)
                } else {
                    Err(format!(
                        "no controller published its state on service prefix {} \
                             within {idle_s} s",
                        cli.service_prefix
                    ))
                };
            }
            None => {
                if interval.is_zero() {
                    std::thread::sleep(Duration::from_micros(200));
                }
            }
        }
    }
}

pub fn json(s: &StateSample, lost: u64) -> serde_json::Value {
    let joints: Vec<serde_json::Value> = s.joint[..(s.axes as usize).min(hal::MAX_AXES)]
        .iter()
        .map(|j| {
            serde_json::json!({
                "name": fixed_str(&j.name), "reference": j.reference, "position": j.position,
                "velocity": j.velocity, "error": j.error, "command": j.command,
                "tde": j.tde, "eps_hat": j.eps_hat
            })
        })
        .collect();
    serde_json::json!({
        "seq": s.seq, "cycle": s.cycle, "t_s": s.t_s, "state": s.state_name(),
        "faults": hal::Faults::from_bits_retain(s.faults).to_string(),
        "status": hal::Status::from_bits_retain(s.status).to_string(),
        "overruns": s.overruns, "wake_latency_ns": s.wake_latency_ns,
        "compute_ns": s.compute_ns, "exchange_ns": s.exchange_ns,
        "lost": lost, "joints": joints
    })
}

pub fn line(s: &StateSample, lost: u64) -> String {
    let mut out = format!(
        "cycle {:>8}  t {:>9.3} s  {:<9} overruns {:<5} lost {:<6}",
        s.cycle,
        s.t_s,
        s.state_name(),
        s.overruns,
        lost
    );
    for j in &s.joint[..(s.axes as usize).min(hal::MAX_AXES)] {
        out += &format!(
            " | {} e {:+.3e} u {:+.3}",
            fixed_str(&j.name),
            j.error,
            j.command
        );
    }
    out
}

/// The next sample at `interval`'s pace: every sample as it comes when zero, else the
/// newest after sleeping `interval` (the ones before it read and counted).
pub fn paced(
    monitor: &mut StateMonitor,
    interval: Duration,
) -> Result<Option<StateSample>, String> {
    if interval.is_zero() {
        monitor.try_next().map_err(|e| e.to_string())
    } else {
        std::thread::sleep(interval);
        monitor
            .latest(Duration::from_millis(1))
            .map_err(|e| e.to_string())
    }
}

/// Prints one sample; an error when stdout is closed (`tdcctl watch | head -1`).
pub fn print(s: &StateSample, lost: u64, as_json: bool) -> std::io::Result<()> {
    use std::io::Write as _;
    let text = if as_json {
        json(s, lost).to_string()
    } else {
        line(s, lost)
    };
    let mut out = std::io::stdout().lock();
    writeln!(out, "{text}").and_then(|()| out.flush())
}
