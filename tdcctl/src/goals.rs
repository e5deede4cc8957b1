//! Goals: `tdcctl move`, `trajectory`, `stream` (each waits for the goal's end and
//! maps it to the exit code).

use std::time::{Duration, Instant};

use api::client;
use api::ipc::command::CommandClient;
use api::ipc::stream::StateMonitor;
use api::{GoalRequest, GoalResponse};
use hal::ipc::IpcConfig;

use crate::Cli;

/// `tdcctl move`: every joint to `to` in `duration_s`.
pub fn move_to(
    cli: &Cli,
    config: &IpcConfig,
    goal_id: u64,
    to: &[f64],
    duration_s: &f64,
    no_wait: &bool,
) -> Result<u8, String> {
    if !(duration_s.is_finite() && *duration_s > 0.0 && *duration_s <= 3600.0) {
        return Err(format!("--duration-s {duration_s}: must be in (0, 3600]"));
    }
    if to.iter().any(|x| !x.is_finite()) {
        return Err(format!("--to {to:?}: every position must be finite"));
    }
    // One position per joint of the controller it goes to: a joint left out
    // would be sent to 0.
    let joints = client::joints(config)?;
    if to.len() != joints.len() {
        return Err(format!(
            "--to gives {} positions: the controller on {} has {} joints ({})",
            to.len(),
            cli.service_prefix,
            joints.len(),
            joints.join(", ")
        ));
    }
    let mut request = GoalRequest::new(GoalRequest::FOLLOW, goal_id, to.len());
    request.count = 1;
    request.waypoints[0].t_s = *duration_s;
    request.waypoints[0].pos[..to.len()].copy_from_slice(to);
    send_goal(config, &request, *no_wait, cli.json)
}

/// `tdcctl trajectory`: a CSV file's waypoints, sent in parts.
pub fn trajectory(
    cli: &Cli,
    config: &IpcConfig,
    goal_id: u64,
    file: &std::path::Path,
    no_wait: &bool,
) -> Result<u8, String> {
    // The axis names come from the controller's own state stream.
    let joints = client::joints(config)?;
    let names: Vec<&str> = joints.iter().map(String::as_str).collect();
    let label = file.display().to_string();
    let text = config::input::read_text(file, config::input::MAX_TRAJECTORY_BYTES)
        .map_err(|e| e.to_string())?;
    let waypoints = controller::plan::parse_csv(&label, &text, &names).map_err(|e| e.0)?;
    if waypoints.len() > GoalRequest::MAX_WAYPOINTS {
        return Err(format!(
            "{label}: {} waypoints: a trajectory has at most {}",
            waypoints.len(),
            GoalRequest::MAX_WAYPOINTS
        ));
    }
    let chunks: Vec<_> = waypoints.chunks(api::message::GOAL_WAYPOINTS).collect();
    let client = CommandClient::open(config).map_err(|e| e.to_string())?;
    for (k, chunk) in chunks.iter().enumerate() {
        let mut request = GoalRequest::new(GoalRequest::FOLLOW, goal_id, names.len());
        request.count = chunk.len() as u32;
        (request.part, request.parts) = (k as u32, chunks.len() as u32);
        for (w, from) in request.waypoints.iter_mut().zip(chunk.iter()) {
            w.t_s = from.t_s;
            w.pos = from.pos;
            if let Some(v) = from.vel {
                w.vel = v;
                w.has |= 1;
            }
            if let Some(a) = from.acc {
                w.acc = a;
                w.has |= 2;
            }
        }
        if k + 1 == chunks.len() {
            return send_goal_with(&client, config, &request, *no_wait, cli.json);
        }
        // A part: answered at once, `part`, `refused` or `aborted`.
        let pending = client.send(&request).map_err(|e| e.to_string())?;
        let r = pending
            .next(Duration::from_secs(5))
            .map_err(|e| e.to_string())?
            .ok_or("the controller did not answer a part within 5 s")?;
        if r.result != GoalResponse::PART {
            print_goal(&r, cli.json);
            return Ok(exit_code(&r));
        }
    }
    Err(format!("{label}: no waypoints"))
}

/// `tdcctl stream`: its arguments checked, then [`stream`].
pub fn stream_to(
    cli: &Cli,
    config: &IpcConfig,
    goal_id: u64,
    to: &[f64],
    duration_s: &f64,
    rate_hz: &f64,
    stop_after_s: &Option<f64>,
) -> Result<u8, String> {
    if !(duration_s.is_finite() && *duration_s > 0.0 && *duration_s <= 3600.0) {
        return Err(format!("--duration-s {duration_s}: must be in (0, 3600]"));
    }
    if !(rate_hz.is_finite() && *rate_hz >= 1.0 && *rate_hz <= 10_000.0) {
        return Err(format!("--rate-hz {rate_hz}: must be in [1, 10000]"));
    }
    if let Some(t) = stop_after_s
        && !(t.is_finite() && *t >= 0.0)
    {
        return Err(format!("--stop-after-s {t}: must be finite and >= 0"));
    }
    if to.iter().any(|x| !x.is_finite()) {
        return Err(format!("--to {to:?}: every position must be finite"));
    }
    stream(
        config,
        goal_id,
        to,
        *duration_s,
        *rate_hz,
        *stop_after_s,
        cli.json,
    )
}

/// Exit codes of a goal's end.
pub fn exit_code(r: &GoalResponse) -> u8 {
    match r.result {
        GoalResponse::SUCCEEDED | GoalResponse::STOPPED | GoalResponse::ACCEPTED => 0,
        GoalResponse::ABORTED => 2,
        GoalResponse::PREEMPTED => 3,
        _ => 1,
    }
}

/// Sends a goal and prints its responses until its end (or its acceptance).
pub fn send_goal(
    config: &IpcConfig,
    request: &GoalRequest,
    no_wait: bool,
    as_json: bool,
) -> Result<u8, String> {
    let client = CommandClient::open(config).map_err(|e| e.to_string())?;
    send_goal_with(&client, config, request, no_wait, as_json)
}

pub fn print_goal(r: &GoalResponse, as_json: bool) {
    #[allow(clippy::print_stdout)]
    if as_json {
        println!(
            "{}",
            serde_json::json!({"goal": r.goal, "result": r.result_name(),
                "cycle": r.cycle, "reason": r.reason()})
        );
    } else if r.reason().is_empty() {
        println!("{} at cycle {}", r.result_name(), r.cycle);
    } else {
        println!("{} at cycle {}: {}", r.result_name(), r.cycle, r.reason());
    }
}

pub fn send_goal_with(
    client: &CommandClient,
    config: &IpcConfig,
    request: &GoalRequest,
    no_wait: bool,
    as_json: bool,
) -> Result<u8, String> {
    let r = client::follow(client, config, request, no_wait, |r| print_goal(r, as_json))?;
    Ok(exit_code(&r))
}

/// `tdcctl stream`: a STREAM goal, its setpoints at `rate_hz`, then a stop.
fn stream(
    config: &IpcConfig,
    goal: u64,
    to: &[f64],
    duration_s: f64,
    rate_hz: f64,
    stop_after_s: Option<f64>,
    as_json: bool,
) -> Result<u8, String> {
    // Where the reference is now: the stream starts there.
    let mut monitor = StateMonitor::open(config).map_err(|e| e.to_string())?;
    let now = monitor
        .latest(Duration::from_secs(2))
        .map_err(|e| e.to_string())?
        .ok_or_else(|| {
            format!(
                "no controller publishes its state on {}",
                config.service_prefix
            )
        })?;
    drop(monitor);
    let axes = (now.axes as usize).min(hal::MAX_AXES);
    if to.len() != axes {
        return Err(format!(
            "--to gives {} positions: the controller on {} has {axes} joints",
            to.len(),
            config.service_prefix
        ));
    }
    let start: Vec<f64> = now.joint[..axes].iter().map(|j| j.reference).collect();
    let client = CommandClient::open(config).map_err(|e| e.to_string())?;
    if !client.server_present() {
        return Err(format!(
            "no controller serves goals on service prefix {} (is it running with --serve?)",
            config.service_prefix
        ));
    }
    // Open before the stream begins: its timeout runs from the acceptance.
    let publisher =
        api::ipc::setpoint::SetpointPublisher::open(config).map_err(|e| e.to_string())?;
    let pending = client
        .send(&GoalRequest::new(GoalRequest::STREAM, goal, axes))
        .map_err(|e| e.to_string())?;
    let first = pending
        .next(Duration::from_secs(5))
        .map_err(|e| e.to_string())?
        .ok_or("the controller did not answer within 5 s (is it running?)")?;
    print_goal(&first, as_json);
    if first.result != GoalResponse::ACCEPTED {
        return Ok(exit_code(&first));
    }
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let began = Instant::now();
    let mut seq = 0u64;
    loop {
        let t = began.elapsed().as_secs_f64();
        if stop_after_s.is_some_and(|s| t >= s) || t >= duration_s {
            break;
        }
        // Minimum jerk: s(τ) = 10τ³ − 15τ⁴ + 6τ⁵.
        let tau = (t / duration_s).clamp(0.0, 1.0);
        let s = tau.powi(3) * (10.0 - 15.0 * tau + 6.0 * tau * tau);
        let ds = 30.0 * tau * tau * (1.0 - tau) * (1.0 - tau) / duration_s;
        let dds = 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * tau * tau) / (duration_s * duration_s);
        seq += 1;
        let mut sp = api::Setpoint {
            seq,
            goal,
            axes: axes as u32,
            ..api::Setpoint::default()
        };
        for i in 0..axes {
            let d = to[i] - start[i];
            sp.pos[i] = start[i] + d * s;
            sp.vel[i] = d * ds;
            sp.acc[i] = d * dds;
        }
        publisher.publish(&sp).map_err(|e| e.to_string())?;
        if let Some(r) = pending.next(Duration::ZERO).map_err(|e| e.to_string())? {
            // The stream ended early (aborted, preempted).
            print_goal(&r, as_json);
            return Ok(exit_code(&r));
        }
        let next = began + period.mul_f64(seq as f64);
        if let Some(wait) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
    }
    if stop_after_s.is_none() {
        // At the target, at rest: a stop ends the stream (preempted by it) and holds.
        // The target is streamed on until the stop has taken over, so that the stream's
        // timeout cannot end it first.
        let stop = client
            .send(&GoalRequest::new(GoalRequest::STOP, goal, 0))
            .map_err(|e| e.to_string())?;
        let mut last = api::Setpoint {
            goal,
            axes: axes as u32,
            ..api::Setpoint::default()
        };
        last.pos[..axes].copy_from_slice(to);
        let until = Instant::now() + Duration::from_secs(5);
        let r = loop {
            if let Some(r) = pending.next(Duration::ZERO).map_err(|e| e.to_string())? {
                break r;
            }
            if Instant::now() >= until {
                return Err("the stream's end did not come within 5 s".into());
            }
            seq += 1;
            last.seq = seq;
            publisher.publish(&last).map_err(|e| e.to_string())?;
            std::thread::sleep(period);
        };
        print_goal(&r, as_json);
        if r.result != GoalResponse::PREEMPTED {
            return Ok(exit_code(&r));
        }
        loop {
            match stop
                .next(Duration::from_secs(5))
                .map_err(|e| e.to_string())?
            {
                Some(s) if s.is_final() => {
                    print_goal(&s, as_json);
                    return Ok(exit_code(&s));
                }
                Some(_) => {}
                None => return Err("the stop did not end within 5 s".into()),
            }
        }
    }
    let r = pending
        .next(Duration::from_secs(10))
        .map_err(|e| e.to_string())?
        .ok_or("the stream's end did not come within 10 s")?;
    print_goal(&r, as_json);
    Ok(exit_code(&r))
}
