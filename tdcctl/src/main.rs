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
//!   length: sent in parts of 16 waypoints), `tdcctl stream`, `tdcctl stop`: goals for a
//!   serving controller (`controller --serve`); each waits
//!   for the goal's end and exits 0 (succeeded, stopped), 1 (refused), 2 (aborted) or
//!   3 (preempted); 4 when nothing could be done (no controller, no answer, a bad
//!   argument).
//! - `tdcctl foxglove`: the state stream served to Foxglove.
//! - The lab's commands (crate `lab`): `tdcctl reproduce`, `tune`, `sweep`,
//!   `sweep-merge`, `replay`, `soak`.
//!
//! Every command takes `--service-prefix` (default `tdc`) and exits non-zero with the
//! reason when it cannot do what was asked. One module per command family: [`state`],
//! [`goals`], [`params`], [`lifecycle`], [`foxglove`]; the requests themselves are
//! `api::client`'s.

mod foxglove;
mod goals;
mod lifecycle;
mod params;
mod state;

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use hal::ipc::IpcConfig;
use lab::{offline, replay, reproduce, soak, sweep, tune};

#[derive(Debug, Parser)]
#[command(version = env!("TDC_VERSION"), about = "Command-line client of a running TDC controller")]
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

fn run(cli: &Cli) -> Result<u8, String> {
    let config = IpcConfig::new(&cli.service_prefix);
    let goal_id = u64::from(std::process::id());
    match &cli.command {
        Command::Status { timeout_s } => state::status(cli, &config, timeout_s),
        Command::Watch {
            count,
            interval_ms,
            idle_s,
        } => state::watch(cli, &config, count, interval_ms, idle_s),
        Command::Move {
            to,
            duration_s,
            no_wait,
        } => goals::move_to(cli, &config, goal_id, to, duration_s, no_wait),
        Command::Trajectory { file, no_wait } => {
            goals::trajectory(cli, &config, goal_id, file, no_wait)
        }
        Command::Stream {
            to,
            duration_s,
            rate_hz,
            stop_after_s,
        } => goals::stream_to(cli, &config, goal_id, to, duration_s, rate_hz, stop_after_s),
        Command::Get { key } => params::get(cli, &config, key),
        Command::Set { assignment } => params::set(cli, &config, assignment),
        Command::Stop => lifecycle::stop(cli, &config, goal_id),
        Command::Reset => lifecycle::reset(cli, &config),
        Command::Enable => lifecycle::enable(cli, &config),
        Command::Estop => lifecycle::estop(cli, &config),
        Command::Foxglove {
            bind,
            port,
            rate_hz,
            idle_s,
        } => foxglove::foxglove(&config, bind, *port, *rate_hz, *idle_s),
        // The lab's commands (crate `lab`).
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
    }
}

fn main() -> ExitCode {
    let cli: Cli = config::cli::parse();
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
