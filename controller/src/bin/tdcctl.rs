//! `tdcctl`: the command-line client of a running controller.
//!
//! - `tdcctl status [--json]`: the controller's latest state (supervisor state, cycle,
//!   overruns, per joint reference, position, error, command), from its state stream.
//! - `tdcctl watch [--json] [--count N] [--interval-ms MS]`: the state, a few times a
//!   second (every sample with `--interval-ms 0`), with the samples this monitor missed.
//! - `tdcctl estop`: raise the emergency stop on the prefix.
//!
//! Every command takes `--service-prefix` (default `tdc`) and exits non-zero with the
//! reason when it cannot do what was asked.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::{Parser, Subcommand};
use hal::StateSample;
use hal::ipc::IpcConfig;
use hal::ipc::stream::StateMonitor;
use hal::message::fixed_str;

#[derive(Debug, Parser)]
#[command(version, about = "Command-line client of a running TDC controller")]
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

fn run(cli: &Cli) -> Result<(), String> {
    let config = IpcConfig::new(&cli.service_prefix);
    match &cli.command {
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
            Ok(())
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
                    print(&s, 0, cli.json);
                    Ok(())
                }
                None => Err(format!(
                    "no controller published its state on service prefix {} within {timeout_s} s",
                    cli.service_prefix
                )),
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
                let sample = if interval.is_zero() {
                    monitor.try_next().map_err(|e| e.to_string())?
                } else {
                    std::thread::sleep(interval);
                    monitor
                        .latest(Duration::from_millis(1))
                        .map_err(|e| e.to_string())?
                };
                match sample {
                    Some(s) => {
                        any = true;
                        last_seen = Instant::now();
                        print(&s, monitor.lost(), cli.json);
                        printed += 1;
                        if *count > 0 && printed >= *count {
                            return Ok(());
                        }
                    }
                    None if last_seen.elapsed() >= idle => {
                        return if any {
                            Ok(())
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
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
