//! `tdcctl foxglove`: the state stream served to Foxglove (its WebSocket protocol, the
//! Foxglove SDK), never touching the loop.

use std::time::{Duration, Instant};

use api::ipc::stream::StateMonitor;
use hal::ipc::IpcConfig;

use crate::state::{json, paced};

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
pub fn foxglove(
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
