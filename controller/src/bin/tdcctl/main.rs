//! `tdcctl`: the command-line client of a running controller.
//!
//! - `tdcctl status [--json]`: the controller's latest state (supervisor state, cycle,
//!   overruns, per joint reference, position, error, command), from its state stream,
//!   and from a serving controller its effective preset and digest, uptime, law, timing
//!   and latched fault.
//! - `tdcctl get KEY`, `tdcctl set KEY=VALUE`: a serving controller's parameters, by
//!   the preset's dotted keys; a set is validated as `--set` is, applied at a cycle
//!   boundary and acknowledged with that cycle.
//! - `tdcctl watch [--json] [--count N] [--interval-ms MS]`: the state, a few times a
//!   second (every sample with `--interval-ms 0`), with the samples this monitor missed.
//! - `tdcctl estop`: raise the emergency stop on the prefix.
//! - `tdcctl move --to q1,q2,… [--duration-s S]`, `tdcctl trajectory FILE.csv` (any
//!   length: sent in parts of 16 waypoints), `tdcctl stop`: goals for a serving controller (`controller --serve`); each waits
//!   for the goal's end and exits 0 (succeeded, stopped), 1 (refused), 2 (aborted) or
//!   3 (preempted); 4 when nothing could be done (no controller, no answer, a bad
//!   argument).
//!
//! Every command takes `--service-prefix` (default `tdc`) and exits non-zero with the
//! reason when it cannot do what was asked.

mod figure;
mod offline;
mod replay;
mod reproduce;
mod soak;
mod sweep;
mod tune;

use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::{Parser, Subcommand};
use hal::ipc::IpcConfig;
use hal::ipc::command::{CommandClient, ParamClient};
use hal::ipc::stream::StateMonitor;
use hal::message::fixed_str;
use hal::{GoalRequest, GoalResponse, ParamRequest, ParamResponse, StateSample};

#[derive(Debug, Parser)]
#[command(version = concat!(env!("CARGO_PKG_VERSION"), " (commit ", env!("TDC_COMMIT"), ")"), about = "Command-line client of a running TDC controller")]
struct Cli {
    /// Prefix of the controller's shared-memory services.
    #[arg(long, default_value = "tdc", global = true)]
    service_prefix: String,
    /// Print JSON (one object per line) instead of a table.
    #[arg(long, global = true)]
    json: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The controller's latest state.
    Status {
        /// How long to wait for a sample, s.
        #[arg(long, default_value_t = 2.0)]
        timeout_s: f64,
    },
    /// The state, refreshed while the controller runs.
    Watch {
        /// Stop after this many lines (0: until the controller stops publishing).
        #[arg(long, default_value_t = 0)]
        count: u64,
        /// Print the newest sample every this many ms (0: every sample).
        #[arg(long, default_value_t = 200)]
        interval_ms: u64,
        /// Stop when no sample has come for this long, s.
        #[arg(long, default_value_t = 2.0)]
        idle_s: f64,
    },
    /// Raise the emergency stop: every controller and drive on the prefix goes to its
    /// safe output at once, latched.
    Estop,
    /// Serve the state stream to Foxglove (its WebSocket protocol, the Foxglove SDK):
    /// channel `/tdc/state`, JSON, one message per sample read. Never touches the loop.
    Foxglove {
        /// Address to listen on.
        #[arg(long, default_value = "127.0.0.1")]
        bind: String,
        /// Port (0: any free one, printed).
        #[arg(long, default_value_t = 8765)]
        port: u16,
        /// Messages per second (0: every sample of the stream, 1 kHz).
        #[arg(long, default_value_t = 100.0)]
        rate_hz: f64,
        /// Stop when no sample has come for this long, s.
        #[arg(long, default_value_t = 5.0)]
        idle_s: f64,
    },
    /// Move every joint to the given positions (SI, comma-separated) in --duration-s,
    /// from where the reference is (a serving controller; preempts a running goal).
    Move {
        #[arg(
            long,
            value_delimiter = ',',
            allow_negative_numbers = true,
            required = true
        )]
        to: Vec<f64>,
        #[arg(long, default_value_t = 2.0)]
        duration_s: f64,
        /// Return once the goal is accepted, without waiting for its end.
        #[arg(long)]
        no_wait: bool,
    },
    /// Follow the waypoints of a CSV file (header `t_s,<axis name>,…`, positions SI,
    /// optional `_vel`/`_acc` columns; times from now), up to 4096 waypoints.
    Trajectory {
        file: std::path::PathBuf,
        #[arg(long)]
        no_wait: bool,
    },
    /// Stream setpoints (a minimum-jerk move to --to in --duration-s, at --rate-hz) as a
    /// planner computing its own would, then stop; with --stop-after-s the setpoints
    /// stop coming early (the controller's setpoint timeout ends the stream).
    Stream {
        #[arg(
            long,
            value_delimiter = ',',
            allow_negative_numbers = true,
            required = true
        )]
        to: Vec<f64>,
        #[arg(long, default_value_t = 2.0)]
        duration_s: f64,
        #[arg(long, default_value_t = 1000.0)]
        rate_hz: f64,
        /// Stop sending after this many seconds and wait for the stream's end.
        #[arg(long)]
        stop_after_s: Option<f64>,
    },
    /// A controlled stop of the motion; the controller then holds.
    Stop,
    /// The effective value of a preset key (e.g. controller.joint.0.mbar).
    Get { key: String },
    /// Set a preset key while the controller runs (the law, its gains, the envelope),
    /// validated as --set is; prints the cycle from which it holds.
    Set {
        #[arg(value_name = "KEY=VALUE")]
        assignment: String,
    },
    /// Clear a latched fault (faulted -> disabled).
    Reset,
    /// Enable a disabled controller: a new session with the drive, holding.
    Enable,
    /// Run the law offline over a recording's inputs (an MCAP file of this controller's:
    /// the reference, the measured positions and raw counts, the preset attached, the
    /// online sets), with --set overrides on top, for re-tuning on hardware logs. Prints
    /// per joint the largest difference to the recorded command and the chattering of
    /// both; without overrides the commands are the recording's bit for bit.
    Replay {
        file: std::path::PathBuf,
        /// Override a preset key for the replay (e.g. controller.joint.0.k_ge_per_s=80).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        /// The law to replay (overrides controller.law).
        #[arg(long, value_parser = config::cli::law_names())]
        law: Option<String>,
        /// Write both commands per cycle to this CSV.
        #[arg(long, value_name = "FILE.csv")]
        out: Option<std::path::PathBuf>,
    },
    /// Every experiment of the paper on the simulator (sections 3.2, 4.1 and 4.2), into
    /// a report folder: OUT/report.md with its tables generated from the runs beside the
    /// paper's columns, and SVG figures (errors, Fig. 3, Fig. 6, Fig. 8 and 10 per law,
    /// the chattering of every run).
    Reproduce {
        #[arg(long, default_value = "out/reproduce")]
        out: std::path::PathBuf,
        /// Worker threads (default: the cores this process may use).
        #[arg(long)]
        jobs: Option<usize>,
    },
    /// Section 3.3's tuning on the simulated plant of a preset, per joint: the M̄ ladder
    /// up to a noisy response (TDC), then on every rung K_GE raised until the command
    /// chatters more than the budget (TDCGE); the best pair kept. Writes OUT/preset.toml
    /// and OUT/report.md with every trial.
    Tune {
        #[command(flatten)]
        base: offline::Base,
        #[arg(long, default_value = "out/tune")]
        out: std::path::PathBuf,
        /// The noise limit of a response: RMS of the error around its 11-cycle moving
        /// average, in encoder increments (quantization alone: 0.29).
        #[arg(long, default_value_t = 0.5)]
        noise_max: f64,
        /// The chattering budget per joint, command unit per s (default: what the
        /// preset's own gains chatter).
        #[arg(long)]
        chatter_max: Option<f64>,
        /// ω_n of the desired error dynamics, rad/s (default: the preset's); ζ = 1.
        #[arg(long)]
        natural_frequency: Option<f64>,
    },
    /// Run every point of a grid of preset keys on the simulator (lockstep, in-process),
    /// in parallel over the cores; one CSV row per point and joint: the maximum and mean
    /// tracking error, the chattering (the command's total variation per second), the
    /// noise of the response. `--shard K/N` runs every N-th point from the K-th, for a
    /// cluster's job array; `tdcctl sweep-merge` joins the shards.
    Sweep {
        #[command(flatten)]
        base: offline::Base,
        /// A key and its values (repeat for more keys; every combination runs), e.g.
        /// --grid controller.joint.0.k_ge_per_s=25,50,100 --grid controller.law=tdc,tdcge
        #[arg(long = "grid", value_name = "KEY=V1,V2,...", required = true)]
        grid: Vec<String>,
        /// This shard of the sweep, K of N.
        #[arg(long, default_value = "1/1", value_name = "K/N")]
        shard: String,
        /// Worker threads (default: the cores this process may use).
        #[arg(long)]
        jobs: Option<usize>,
        #[arg(long, default_value = "out/sweep.csv")]
        out: std::path::PathBuf,
    },
    /// Join the shards of one sweep into one CSV; refuses shards of another sweep, a
    /// point twice, or a missing point.
    SweepMerge {
        #[arg(long, required = true)]
        out: std::path::PathBuf,
        #[arg(required = true)]
        inputs: Vec<std::path::PathBuf>,
    },
    /// A hardware-free soak: for each preset in turn a serving controller and plant-sim
    /// over iceoryx2 in lockstep, driven for the simulated duration with random
    /// trajectories, the laws in turn, parameter sets and injected faults; every check
    /// named in the report (OUT/report.md, .json, SVG figures). Exit 0 when all held.
    Soak {
        /// An embedded preset (repeat for several, run in turn).
        #[arg(long = "preset", default_value = "faraman-at2", value_parser = clap::builder::PossibleValuesParser::new(config::EMBEDDED.map(|(n, _)| n)))]
        presets: Vec<String>,
        /// Simulated hours per preset.
        #[arg(long, conflicts_with = "minutes")]
        hours: Option<f64>,
        /// Simulated minutes per preset (default 10).
        #[arg(long)]
        minutes: Option<f64>,
        /// Seed of the trajectories, the parameter changes and the fault schedule.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Faults injected per preset (at most 8), spread over the run, kinds in turn:
        /// torque step, encoder jump, noise burst, device error.
        #[arg(long, default_value_t = 8)]
        faults: usize,
        /// Folder of the report.
        #[arg(long, default_value = "out/soak")]
        out: std::path::PathBuf,
        /// The controller executable (default: next to this one).
        #[arg(long, value_name = "PATH")]
        controller: Option<std::path::PathBuf>,
        /// A progress line every this many seconds when stderr is not a terminal (on
        /// one: a progress bar).
        #[arg(long, default_value_t = 10.0)]
        every_s: f64,
    },
}

/// One request to the parameter service and its answer (within 5 s).
fn param(config: &IpcConfig, op: u32, arg: &str) -> Result<ParamResponse, String> {
    let client = ParamClient::open(config).map_err(|e| e.to_string())?;
    if !client.server_present() {
        return Err(format!(
            "no controller serves parameters on service prefix {} (is it running with --serve?)",
            config.service_prefix
        ));
    }
    ask(&client, op, arg)
}

/// One request on an open parameter client, and its answer: within 5 s, an enable
/// within 60 (it waits for the drive's handshake, up to its start-up timeout).
fn ask(client: &ParamClient, op: u32, arg: &str) -> Result<ParamResponse, String> {
    let wait = if op == ParamRequest::ENABLE {
        Duration::from_secs(60)
    } else {
        Duration::from_secs(5)
    };
    if arg.len() > hal::message::ARG_BYTES {
        return Err(format!(
            "{arg:?}: {} bytes, at most {}",
            arg.len(),
            hal::message::ARG_BYTES
        ));
    }
    let pending = client
        .send(&ParamRequest::new(op, u64::from(std::process::id()), arg))
        .map_err(|e| e.to_string())?;
    pending
        .next(wait)
        .map_err(|e| e.to_string())?
        .ok_or_else(|| {
            format!(
                "the controller did not answer {arg:?} within {} s (is it running?)",
                wait.as_secs()
            )
        })
}

/// Prints a parameter answer; 0 if taken, 1 if refused.
fn print_param(r: &ParamResponse, as_json: bool) -> u8 {
    let ok = r.result == ParamResponse::OK;
    #[allow(clippy::print_stdout)]
    if as_json {
        println!(
            "{}",
            serde_json::json!({"result": if ok { "ok" } else { "refused" },
                "cycle": r.cycle, "text": r.text()})
        );
    } else if ok {
        println!("{} (cycle {})", r.text(), r.cycle);
    }
    if ok {
        0
    } else {
        if !as_json {
            eprintln!("refused: {}", r.text());
        }
        1
    }
}

/// The controller's joint names, from one sample of its state stream (the monitor is
/// closed again at once: it holds one of the stream's places).
fn controller_joints(config: &IpcConfig) -> Result<Vec<String>, String> {
    let mut monitor = StateMonitor::open(config).map_err(|e| e.to_string())?;
    let s = monitor
        .latest(Duration::from_secs(2))
        .map_err(|e| e.to_string())?
        .ok_or_else(|| {
            let serving = ParamClient::open(config)
                .ok()
                .is_some_and(|c| c.server_present());
            if serving {
                format!(
                    "the controller on service prefix {} runs no session (a fault ended it: \
                     see `tdcctl status`, then `tdcctl reset` and `tdcctl enable`)",
                    config.service_prefix
                )
            } else {
                format!(
                    "no controller publishes its state on service prefix {}",
                    config.service_prefix
                )
            }
        })?;
    Ok(s.joint[..(s.axes as usize).min(hal::MAX_AXES)]
        .iter()
        .map(|j| fixed_str(&j.name).to_owned())
        .collect())
}

/// Exit codes of a goal's end.
fn exit_code(r: &GoalResponse) -> u8 {
    match r.result {
        GoalResponse::SUCCEEDED | GoalResponse::STOPPED | GoalResponse::ACCEPTED => 0,
        GoalResponse::ABORTED => 2,
        GoalResponse::PREEMPTED => 3,
        _ => 1,
    }
}

/// Sends a goal and prints its responses until its end (or its acceptance).
fn send_goal(
    config: &IpcConfig,
    request: &GoalRequest,
    no_wait: bool,
    as_json: bool,
) -> Result<u8, String> {
    let client = CommandClient::open(config).map_err(|e| e.to_string())?;
    send_goal_with(&client, config, request, no_wait, as_json)
}

fn print_goal(r: &GoalResponse, as_json: bool) {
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

fn send_goal_with(
    client: &CommandClient,
    config: &IpcConfig,
    request: &GoalRequest,
    no_wait: bool,
    as_json: bool,
) -> Result<u8, String> {
    if !client.server_present() {
        return Err(format!(
            "no controller serves goals on service prefix {} (is it running with --serve?)",
            config.service_prefix
        ));
    }
    let pending = client.send(request).map_err(|e| e.to_string())?;
    // A live controller answers at once (accepted or refused); one that does not is
    // gone (a crashed controller's service can still look served).
    let mut answered = false;
    let asked = std::time::Instant::now();
    loop {
        match pending
            .next(Duration::from_secs(5))
            .map_err(|e| e.to_string())?
        {
            Some(r) => {
                answered = true;
                print_goal(&r, as_json);
                if r.is_final() || no_wait {
                    return Ok(exit_code(&r));
                }
            }
            None if !pending.is_connected() => {
                return Err("the controller ended the goal without a result (it stopped?)".into());
            }
            None if !answered && asked.elapsed() >= Duration::from_secs(5) => {
                return Err("the controller did not answer within 5 s (is it running?)".into());
            }
            None => {}
        }
    }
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
        hal::ipc::setpoint::SetpointPublisher::open(config).map_err(|e| e.to_string())?;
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
        let mut sp = hal::Setpoint {
            seq,
            goal,
            axes: axes as u32,
            ..hal::Setpoint::default()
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
        let mut last = hal::Setpoint {
            goal,
            axes: axes as u32,
            ..hal::Setpoint::default()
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

/// The JSON schema of the bridge's `/tdc/state` messages (the state sample, SI units).
fn foxglove_schema() -> serde_json::Value {
    let number = |d: &str| serde_json::json!({"type": "number", "description": d});
    let joint = serde_json::json!({
        "type": "object",
        "properties": {
            "name": {"type": "string"},
            "reference": number("θd, rad or m"), "position": number("θ, rad or m"),
            "velocity": number("the law's estimate of θ̇, rad/s or m/s"),
            "error": number("θd − θ, rad or m"), "command": number("u, N·m or V"),
            "tde": number("the time-delay estimate, N·m or V"),
            "eps_hat": number("TDCGE's ε̂, rad/s² or m/s²")
        }
    });
    serde_json::json!({
        "type": "object",
        "title": "tdc.State",
        "properties": {
            "seq": {"type": "integer"}, "cycle": {"type": "integer"},
            "t_s": number("the run's time, s"),
            "state": {"type": "string", "description": "the supervisor's state"},
            "faults": {"type": "string"}, "status": {"type": "string"},
            "overruns": {"type": "integer"},
            "wake_latency_ns": {"type": "integer"}, "compute_ns": {"type": "integer"},
            "exchange_ns": {"type": "integer"}, "lost": {"type": "integer"},
            "joints": {"type": "array", "items": joint}
        }
    })
}

/// `tdcctl foxglove`: the state stream on a Foxglove WebSocket server.
fn foxglove(
    config: &IpcConfig,
    bind: &str,
    port: u16,
    rate_hz: f64,
    idle_s: f64,
) -> Result<u8, String> {
    if !(rate_hz.is_finite() && (0.0..=10_000.0).contains(&rate_hz)) {
        return Err(format!(
            "--rate-hz {rate_hz}: must be in [0, 10000] (0: every sample)"
        ));
    }
    if !(idle_s.is_finite() && idle_s > 0.0 && idle_s <= 86_400.0) {
        return Err(format!("--idle-s {idle_s}: must be in (0, 86400]"));
    }
    let mut monitor = StateMonitor::open(config).map_err(|e| e.to_string())?;
    let server = foxglove::WebSocketServer::new()
        .name(format!("tdc {}", config.service_prefix))
        .bind(bind, port)
        .start_blocking()
        .map_err(|e| format!("--bind {bind} --port {port}: cannot serve: {e}"))?;
    let schema = foxglove_schema().to_string();
    let channel = foxglove::ChannelBuilder::new("/tdc/state")
        .message_encoding("json")
        .schema(foxglove::Schema::new(
            "tdc.State",
            "jsonschema",
            schema.into_bytes(),
        ))
        .build_raw()
        .map_err(|e| format!("cannot make the /tdc/state channel: {e}"))?;
    eprintln!(
        "serving {} to Foxglove on ws://{bind}:{} (channel /tdc/state)",
        config.service_prefix,
        server.port()
    );
    let interval = if rate_hz > 0.0 {
        Duration::from_secs_f64(1.0 / rate_hz)
    } else {
        Duration::ZERO
    };
    let idle = Duration::from_secs_f64(idle_s);
    let mut last_seen = Instant::now();
    let mut sent = 0u64;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = std::sync::Arc::clone(&stop);
    let _ = ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::Relaxed));
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        let sample = paced(&mut monitor, interval)?;
        match sample {
            Some(s) => {
                last_seen = Instant::now();
                channel.log(json(&s, monitor.lost()).to_string().as_bytes());
                sent += 1;
            }
            None if last_seen.elapsed() >= idle => break,
            None if interval.is_zero() => std::thread::sleep(Duration::from_micros(200)),
            None => {}
        }
    }
    server.stop().wait_blocking();
    eprintln!("{sent} messages served, {} samples missed", monitor.lost());
    Ok(0)
}

fn json(s: &StateSample, lost: u64) -> serde_json::Value {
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

fn line(s: &StateSample, lost: u64) -> String {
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
fn paced(monitor: &mut StateMonitor, interval: Duration) -> Result<Option<StateSample>, String> {
    if interval.is_zero() {
        monitor.try_next().map_err(|e| e.to_string())
    } else {
        std::thread::sleep(interval);
        monitor
            .latest(Duration::from_millis(1))
            .map_err(|e| e.to_string())
    }
}

fn print(s: &StateSample, lost: u64, as_json: bool) {
    #[allow(clippy::print_stdout)]
    {
        if as_json {
            println!("{}", json(s, lost));
        } else {
            println!("{}", line(s, lost));
        }
    }
}

fn run(cli: &Cli) -> Result<u8, String> {
    let config = IpcConfig::new(&cli.service_prefix);
    let goal_id = u64::from(std::process::id());
    match &cli.command {
        Command::Move {
            to,
            duration_s,
            no_wait,
        } => {
            if !(duration_s.is_finite() && *duration_s > 0.0 && *duration_s <= 3600.0) {
                return Err(format!("--duration-s {duration_s}: must be in (0, 3600]"));
            }
            if to.iter().any(|x| !x.is_finite()) {
                return Err(format!("--to {to:?}: every position must be finite"));
            }
            // One position per joint of the controller it goes to: a joint left out
            // would be sent to 0.
            let joints = controller_joints(&config)?;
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
            send_goal(&config, &request, *no_wait, cli.json)
        }
        Command::Trajectory { file, no_wait } => {
            // The axis names come from the controller's own state stream.
            let joints = controller_joints(&config)?;
            let names: Vec<&str> = joints.iter().map(String::as_str).collect();
            let label = file.display().to_string();
            let text = std::fs::read_to_string(file).map_err(|e| format!("{label}: {e}"))?;
            let waypoints = controller::plan::parse_csv(&label, &text, &names).map_err(|e| e.0)?;
            if waypoints.len() > GoalRequest::MAX_WAYPOINTS {
                return Err(format!(
                    "{label}: {} waypoints: a trajectory has at most {}",
                    waypoints.len(),
                    GoalRequest::MAX_WAYPOINTS
                ));
            }
            let chunks: Vec<_> = waypoints.chunks(hal::message::GOAL_WAYPOINTS).collect();
            let client = CommandClient::open(&config).map_err(|e| e.to_string())?;
            for (k, chunk) in chunks.iter().enumerate() {
                let mut request = GoalRequest::new(GoalRequest::FOLLOW, goal_id, names.len());
                request.count = chunk.len() as u32;
                request.more = u32::from(k + 1 < chunks.len());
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
                if request.more == 0 {
                    return send_goal_with(&client, &config, &request, *no_wait, cli.json);
                }
                // A part: answered at once, `part` or `refused`.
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
        Command::Stream {
            to,
            duration_s,
            rate_hz,
            stop_after_s,
        } => {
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
                &config,
                goal_id,
                to,
                *duration_s,
                *rate_hz,
                *stop_after_s,
                cli.json,
            )
        }
        Command::Stop => {
            let request = GoalRequest::new(GoalRequest::STOP, goal_id, 0);
            send_goal(&config, &request, false, cli.json)
        }
        Command::Get { key } => {
            let r = param(&config, ParamRequest::GET, key)?;
            Ok(print_param(&r, cli.json))
        }
        Command::Set { assignment } => {
            let r = param(&config, ParamRequest::SET, assignment)?;
            Ok(print_param(&r, cli.json))
        }
        Command::Reset => {
            let r = param(&config, ParamRequest::RESET, "")?;
            Ok(print_param(&r, cli.json))
        }
        Command::Enable => {
            let r = param(&config, ParamRequest::ENABLE, "")?;
            Ok(print_param(&r, cli.json))
        }
        Command::Foxglove {
            bind,
            port,
            rate_hz,
            idle_s,
        } => foxglove(&config, bind, *port, *rate_hz, *idle_s),
        Command::Replay {
            file,
            overrides,
            law,
            out,
        } => {
            let mut all = overrides.clone();
            if let Some(l) = law {
                all.push(config::string_override("controller.law", l));
            }
            replay::run(file, &all, out.as_deref())
        }
        Command::Sweep {
            base,
            grid,
            shard,
            jobs,
            out,
        } => {
            if *jobs == Some(0) {
                return Err("--jobs 0: at least one worker".into());
            }
            sweep::run(&sweep::Args {
                base: base.clone(),
                grid: grid
                    .iter()
                    .map(|g| sweep::axis(g))
                    .collect::<Result<_, _>>()?,
                shard: sweep::shard(shard)?,
                jobs: *jobs,
                out: out.clone(),
            })
        }
        Command::SweepMerge { out, inputs } => sweep::merge(inputs, out),
        Command::Tune {
            base,
            out,
            noise_max,
            chatter_max,
            natural_frequency,
        } => tune::run(&tune::Args {
            base: base.clone(),
            out: out.clone(),
            noise_max: *noise_max,
            chatter_max: *chatter_max,
            natural_frequency: *natural_frequency,
        }),
        Command::Reproduce { out, jobs } => {
            if *jobs == Some(0) {
                return Err("--jobs 0: at least one worker".into());
            }
            reproduce::run(out, *jobs)
        }
        Command::Soak {
            presets,
            hours,
            minutes,
            seed,
            faults,
            out,
            controller,
            every_s,
        } => {
            let duration_s = match (hours, minutes) {
                (Some(h), _) => h * 3600.0,
                (None, Some(m)) => m * 60.0,
                (None, None) => 600.0,
            };
            let controller = match controller {
                Some(p) => p.clone(),
                None => std::env::current_exe()
                    .map_err(|e| format!("cannot find this executable: {e}"))?
                    .with_file_name("controller"),
            };
            soak::run(&soak::Args {
                presets: presets.clone(),
                duration_s,
                seed: *seed,
                faults: *faults,
                out: out.clone(),
                controller,
                every_s: *every_s,
                prefix: cli.service_prefix.clone(),
            })
        }
        Command::Estop => {
            let n = hal::ipc::estop::raise(&config).map_err(|e| e.to_string())?;
            if n == 0 {
                return Err(format!(
                    "no controller or drive watches the emergency stop on service prefix {}",
                    cli.service_prefix
                ));
            }
            eprintln!(
                "emergency stop raised on {} ({n} watching)",
                cli.service_prefix
            );
            Ok(0)
        }
        Command::Status { timeout_s } => {
            if !(timeout_s.is_finite() && *timeout_s > 0.0 && *timeout_s <= 3600.0) {
                return Err(format!("--timeout-s {timeout_s}: must be in (0, 3600]"));
            }
            let mut monitor = StateMonitor::open(&config).map_err(|e| e.to_string())?;
            match monitor
                .latest(Duration::from_secs_f64(*timeout_s))
                .map_err(|e| e.to_string())?
            {
                Some(s) => {
                    // A serving controller adds its preset, digest, uptime and faults.
                    let served = param(&config, ParamRequest::STATUS, "")
                        .ok()
                        .and_then(|r| serde_json::from_str::<serde_json::Value>(r.text()).ok());
                    #[allow(clippy::print_stdout)]
                    if cli.json {
                        let mut v = json(&s, 0);
                        if let (Some(serde_json::Value::Object(m)), Some(o)) =
                            (served, v.as_object_mut())
                        {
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
                None => match param(&config, ParamRequest::STATUS, "") {
                    Ok(r) => {
                        #[allow(clippy::print_stdout)]
                        if cli.json {
                            println!("{}", r.text());
                        } else {
                            let v: serde_json::Value =
                                serde_json::from_str(r.text()).unwrap_or_default();
                            println!(
                                "{} (no session runs) at cycle {}: {}",
                                v["state"].as_str().unwrap_or("?"),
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
        Command::Watch {
            count,
            interval_ms,
            idle_s,
        } => {
            if !(idle_s.is_finite() && *idle_s > 0.0 && *idle_s <= 3600.0) {
                return Err(format!("--idle-s {idle_s}: must be in (0, 3600]"));
            }
            let mut monitor = StateMonitor::open(&config).map_err(|e| e.to_string())?;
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
                        print(&s, monitor.lost(), cli.json);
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
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("error: {e}");
            // 4: nothing was done (no controller, no answer, a transport error), apart
            // from 1 (refused) for scripts.
            ExitCode::from(4)
        }
    }
}
