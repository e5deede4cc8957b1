//! `tdcctl soak`: a hardware-free soak over the same processes and channels as beside a
//! drive. For each preset in turn it starts a serving controller in lockstep with
//! plant-sim (`controller --serve --spawn-plant --mode lockstep`, iceoryx2) and, for the
//! given simulated duration, drives it as a client would:
//!
//! - seeded random waypoint trajectories inside the preset's envelope, one after
//!   another, each of which must succeed (the controller checks every cycle against
//!   the path tolerance and the end against the goal tolerance);
//! - the laws in turn and a gain changed through the parameter service, each set read
//!   back, and now and then a bad set that must be refused with its key named;
//! - faults scheduled in plant-sim (`plant.fault`), kinds in turn: a torque step and a
//!   noise burst must be ridden through (no session ends in their window); an encoder
//!   jump and a transient device error must end the session with their documented
//!   cause within [`REACTION_CYCLES`] of the fault, after which the soak resets and
//!   enables a new session and goes on;
//! - the state stream read in full: every sample finite, its sequence and cycle never
//!   going back or repeating, the samples missed counted (the stream is lossy by
//!   design; the drive's channels are not: a gap there faults the run, and the soak
//!   fails on any session end it did not inject);
//! - both processes' resident memory sampled four times a second, flat within 1 MiB
//!   from the end of the first trajectory (at least 1 s in) to the stop.
//!
//! A progress bar (rate and ETA) on a terminal, a line every `--every-s` otherwise. The
//! report: `OUT/report.json`, `OUT/report.md` and SVG figures (the error envelope per
//! preset, resident memory over time).

use std::io::IsTerminal as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use api::client::ask as param;
use api::ipc::command::{CommandClient, ParamClient};
use api::ipc::stream::StateMonitor;
use api::{GoalRequest, GoalResponse, ParamRequest, ParamResponse};
use hal::ipc::IpcConfig;
use rand::{Rng as _, SeedableRng as _};

/// How many control periods after its scheduled time an injected fault that ends the
/// session may take to do so: the reaction is the cycle it is seen (reliability.md's
/// table), plus one period because the drive reads the position for the next cycle.
pub const REACTION_CYCLES: u64 = 2;

/// Error-envelope bins per preset run (the figure's resolution).
const BINS: usize = 400;

#[derive(Debug, Clone)]
pub struct Args {
    pub presets: Vec<String>,
    pub duration_s: f64,
    pub seed: u64,
    pub faults: usize,
    pub out: PathBuf,
    pub controller: PathBuf,
    pub every_s: f64,
    pub prefix: String,
}

/// What the soak expects of a fault it injects.
#[derive(Debug, Clone, serde::Serialize)]
struct Injected {
    kind: &'static str,
    axis: usize,
    at_s: f64,
    duration_s: f64,
    /// The TOML inline table for `plant.fault`.
    #[serde(skip)]
    table: String,
    /// Ends the session with a cause containing this; `None`: ridden through.
    ends_with: Option<String>,
    /// What happened: the cycle the session ended at, or none.
    met_at_cycle: Option<u64>,
}

#[derive(Debug, Default, Clone, serde::Serialize)]
struct StreamCheck {
    samples: u64,
    missed: u64,
    non_finite: u64,
    out_of_order: u64,
    #[serde(skip)]
    last_seq: Option<u64>,
    #[serde(skip)]
    last_cycle: Option<u64>,
    /// Per bin: the largest |e| per joint seen in its samples.
    #[serde(skip)]
    envelope: Vec<[f64; hal::MAX_AXES]>,
}

#[derive(Debug, Clone, Copy, serde::Serialize)]
struct MemSample {
    wall_s: f64,
    controller_kib: i64,
    plant_sim_kib: i64,
}

#[derive(Debug, Default, serde::Serialize)]
struct PresetReport {
    preset: String,
    simulated_s: f64,
    wall_s: f64,
    cycles: u64,
    trajectories: u64,
    succeeded: u64,
    waypoints: u64,
    parameter_sets: u64,
    refused_as_expected: u64,
    law_switches: u64,
    sessions: u64,
    faults: Vec<Injected>,
    stream: StreamCheck,
    memory: Vec<MemSample>,
    /// Wall time (on the memory samples' clock) from which memory must stay flat.
    warm_s: f64,
    max_abs_error: Vec<f64>,
    summary: serde_json::Value,
    failures: Vec<String>,
}

/// The samples from `warm_s` in (the first trajectory done, at least 1 s: both
/// processes have mapped everything a session uses by then) while both ran.
fn steady(memory: &[MemSample], warm_s: f64) -> Vec<&MemSample> {
    memory
        .iter()
        .filter(|m| m.wall_s >= warm_s && m.controller_kib > 0 && m.plant_sim_kib > 0)
        .collect()
}

/// Resident memory of a process, KiB (-1 when gone).
fn rss_kib(pid: u32) -> i64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse().ok())
        })
        .unwrap_or(-1)
}

fn first_child(pid: u32) -> Option<u32> {
    std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children"))
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

fn status(client: &ParamClient) -> Result<serde_json::Value, String> {
    let r = param(client, ParamRequest::STATUS, "")?;
    serde_json::from_str(r.text()).map_err(|e| format!("status: {e}"))
}

/// Sends a trajectory (in parts) and waits for its end.
fn follow(
    client: &CommandClient,
    goal: u64,
    axes: usize,
    waypoints: &[(f64, [f64; hal::MAX_AXES])],
) -> Result<GoalResponse, String> {
    let chunks: Vec<_> = waypoints.chunks(api::message::GOAL_WAYPOINTS).collect();
    for (k, chunk) in chunks.iter().enumerate() {
        let mut request = GoalRequest::new(GoalRequest::FOLLOW, goal, axes);
        request.count = chunk.len() as u32;
        (request.part, request.parts) = (k as u32, chunks.len() as u32);
        for (w, (t, pos)) in request.waypoints.iter_mut().zip(chunk.iter()) {
            w.t_s = *t;
            w.pos = *pos;
        }
        let pending = client.send(&request).map_err(|e| e.to_string())?;
        let mut last = Instant::now();
        loop {
            match pending
                .next(Duration::from_secs(1))
                .map_err(|e| e.to_string())?
            {
                Some(r) if r.result == GoalResponse::PART && k + 1 < chunks.len() => break,
                Some(r) if r.is_final() => return Ok(r),
                Some(_) => last = Instant::now(),
                None if !pending.is_connected() => {
                    return Err("the controller ended the goal without a result".into());
                }
                // A goal in lockstep lasts well under a minute of wall time.
                None if last.elapsed() > Duration::from_secs(120) => {
                    return Err(format!("goal {goal}: no end within 120 s of wall time"));
                }
                None => {}
            }
        }
    }
    Err("no waypoints".into())
}

/// The faults of one preset run: kinds in turn, spread over the run.
fn schedule(
    preset: &config::Preset,
    n: usize,
    duration_s: f64,
    rng: &mut rand_pcg::Pcg64Mcg,
) -> Result<Vec<Injected>, String> {
    if n > 8 {
        return Err(format!("--faults {n}: at most 8 per preset (plant.fault)"));
    }
    let gap = duration_s / (n as f64 + 1.0);
    if n > 0 && gap < 10.0 {
        return Err(format!(
            "--faults {n} over {duration_s} s: faults {gap:.1} s apart; they need at least 10 s \
             (a longer soak or fewer faults)"
        ));
    }
    let axes = preset.axes();
    let mut out = Vec::new();
    for i in 0..n {
        let at_s = ((gap * (i as f64 + 1.0) + rng.random_range(-0.2..0.2) * gap) * 1000.0).round()
            / 1000.0;
        let axis = rng.random_range(0..axes);
        let a = &preset.drive.axis[axis];
        let e = &preset.controller.envelope[axis];
        let (kind, duration_s, table, ends_with) = match i % 4 {
            0 => {
                let value = 0.02 * a.command_limit;
                (
                    "torque_step",
                    0.5,
                    format!("value={value}, duration_s=0.5"),
                    None,
                )
            }
            1 => {
                // Three times the largest step the envelope lets through.
                let counts = (3.0 * e.feedback_step_max / a.encoder.resolution()).ceil();
                (
                    "encoder_jump",
                    0.0,
                    format!("counts={counts}"),
                    Some(format!("axis {axis} feedback_step_max")),
                )
            }
            2 => (
                "noise_burst",
                0.5,
                "counts=2.0, duration_s=0.5".to_owned(),
                None,
            ),
            _ => (
                "device_error",
                0.05,
                "duration_s=0.05".to_owned(),
                Some(format!("drive fault: device (axis {axis}: encoder")),
            ),
        };
        out.push(Injected {
            kind,
            axis,
            at_s,
            duration_s,
            table: format!("{{kind=\"{kind}\", axis={axis}, at_s={at_s}, {table}}}"),
            ends_with,
            met_at_cycle: None,
        });
    }
    Ok(out)
}

/// A random trajectory from `from`: waypoints around the centre of the motion, spaced so
/// that a quintic segment between two of them stays within half the envelope's speed
/// and acceleration.
fn trajectory(
    preset: &config::Preset,
    rng: &mut rand_pcg::Pcg64Mcg,
) -> Vec<(f64, [f64; hal::MAX_AXES])> {
    let axes = preset.axes();
    let count = rng.random_range(4..=24);
    let mut t = 0.0;
    let mut out = Vec::with_capacity(count);
    for k in 0..count {
        let spacing: f64 = rng.random_range(1.5..3.0);
        t += spacing;
        let mut pos = [0.0; hal::MAX_AXES];
        for j in 0..axes {
            let e = &preset.controller.envelope[j];
            let home = preset.trajectory.home[j];
            // A quintic rest-to-rest over T peaks at 1.875 Δ/T and 5.77 Δ/T².
            let by_speed = 0.5 * e.velocity_max * 1.5 / 1.875;
            let by_accel = 0.5 * e.acceleration_max * 1.5 * 1.5 / 5.774;
            let by_range = 0.25 * (e.position_max - e.position_min);
            let spread = 0.5 * by_speed.min(by_accel).min(by_range);
            // The last waypoint goes back to the centre.
            pos[j] = if k + 1 == count {
                home
            } else {
                home + rng.random_range(-spread..spread)
            };
        }
        out.push(((t * 1000.0).round() / 1000.0, pos));
    }
    out
}

fn read_stream(
    config: IpcConfig,
    check: Arc<Mutex<StreamCheck>>,
    bin_s: f64,
    stop: Arc<AtomicBool>,
) {
    let Ok(mut monitor) = StateMonitor::open(&config) else {
        return;
    };
    let mut batch = Vec::with_capacity(4096);
    while !stop.load(Ordering::Relaxed) {
        batch.clear();
        while batch.len() < 4096 {
            match monitor.try_next() {
                Ok(Some(s)) => batch.push(s),
                _ => break,
            }
        }
        // Paced: the pair needs both cores more than the soak needs every sample (the
        // stream is lossy by design; the ones read are checked).
        std::thread::sleep(Duration::from_millis(2));
        if batch.is_empty() {
            continue;
        }
        let mut c = check
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        c.missed = monitor.lost();
        for s in &batch {
            c.samples += 1;
            if c.last_seq.is_some_and(|q| s.seq <= q) || c.last_cycle.is_some_and(|q| s.cycle < q) {
                c.out_of_order += 1;
            }
            c.last_seq = Some(s.seq);
            c.last_cycle = Some(s.cycle);
            let axes = (s.axes as usize).min(hal::MAX_AXES);
            let finite = s.t_s.is_finite()
                && s.joint[..axes].iter().all(|j| {
                    [
                        j.reference,
                        j.position,
                        j.velocity,
                        j.error,
                        j.command,
                        j.tde,
                        j.eps_hat,
                    ]
                    .iter()
                    .all(|x| x.is_finite())
                });
            if !finite {
                c.non_finite += 1;
                continue;
            }
            let bin = ((s.t_s / bin_s) as usize).min(BINS - 1);
            for (m, j) in c.envelope[bin].iter_mut().zip(&s.joint[..axes]) {
                *m = m.max(j.error.abs());
            }
        }
    }
}

struct Pair {
    child: Child,
    prefix: String,
}

impl Drop for Pair {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

struct Progress {
    bar: Option<indicatif::ProgressBar>,
    every: Duration,
    last: Instant,
    began: Instant,
    total_s: f64,
}

impl Progress {
    fn new(total_s: f64, every_s: f64) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = indicatif::ProgressBar::new(total_s.ceil() as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{spinner} {msg} [{bar:40}] {pos}/{len} simulated s, {per_sec}, ETA {eta}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            bar
        });
        Self {
            bar,
            every: Duration::from_secs_f64(every_s),
            last: Instant::now(),
            began: Instant::now(),
            total_s,
        }
    }

    fn update(&mut self, done_s: f64, msg: &str) {
        match &self.bar {
            Some(bar) => {
                bar.set_position(done_s as u64);
                bar.set_message(msg.to_owned());
            }
            None if self.last.elapsed() >= self.every => {
                self.last = Instant::now();
                let wall = self.began.elapsed().as_secs_f64();
                let rate = done_s / wall.max(1e-9);
                eprintln!(
                    "soak: {done_s:.0} of {:.0} simulated s ({rate:.0}× real time, ETA {:.0} s): {msg}",
                    self.total_s,
                    (self.total_s - done_s).max(0.0) / rate.max(1e-9)
                );
            }
            None => {}
        }
    }

    fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}

/// One preset's run.
fn run_preset(
    args: &Args,
    name: &str,
    index: usize,
    progress: &mut Progress,
    done_before_s: f64,
) -> Result<PresetReport, String> {
    let source = config::Source::embedded(name).ok_or_else(|| {
        format!(
            "--preset {name}: not an embedded preset ({})",
            config::EMBEDDED.map(|(n, _)| n).join(", ")
        )
    })?;
    let preset = config::load(&source, &[]).map_err(|e| e.to_string())?;
    let axes = preset.axes();
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(args.seed.wrapping_add(index as u64));
    let mut faults = schedule(&preset, args.faults, args.duration_s, &mut rng)?;
    let dir = args.out.join(name);
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let prefix = format!("{}-{}-{index}", args.prefix, std::process::id());
    let summary_path = dir.join("summary.json");
    let log_path = dir.join("controller.log");
    let log =
        std::fs::File::create(&log_path).map_err(|e| format!("{}: {e}", log_path.display()))?;
    let mut cmd = std::process::Command::new(&args.controller);
    cmd.args([
        "--preset",
        name,
        "--backend",
        "iceoryx2",
        "--spawn-plant",
        "--mode",
        "lockstep",
    ])
    .args(["--serve", "--service-prefix", &prefix, "--progress-s", "30"])
    .arg("--summary-json")
    .arg(&summary_path)
    .env("NO_COLOR", "1")
    .stdout(Stdio::null())
    .stderr(log);
    if !faults.is_empty() {
        let tables: Vec<&str> = faults.iter().map(|f| f.table.as_str()).collect();
        cmd.args(["--set", &format!("plant.fault=[{}]", tables.join(", "))]);
    }
    // If the soak dies (kill -9), its controller is told to stop (a controlled stop,
    // then plant-sim stopped): no pair is left serving.
    // SAFETY: prctl(2) in the child before exec, async-signal-safe.
    unsafe {
        use std::os::unix::process::CommandExt as _;
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGINT);
            Ok(())
        });
    }
    let child = cmd
        .spawn()
        .map_err(|e| format!("{}: cannot start: {e}", args.controller.display()))?;
    let pair = Pair { child, prefix };
    let pid = pair.child.id();
    let config = IpcConfig::new(&pair.prefix);
    let params = ParamClient::open(&config).map_err(|e| e.to_string())?;
    let began = Instant::now();
    while !params.server_present() || status(&params).is_err() {
        if began.elapsed() > Duration::from_secs(30) {
            return Err(format!(
                "{name}: the controller did not come up within 30 s (see {})",
                log_path.display()
            ));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let goals = CommandClient::open(&config).map_err(|e| e.to_string())?;
    let stop = Arc::new(AtomicBool::new(false));
    let check = Arc::new(Mutex::new(StreamCheck {
        envelope: vec![[0.0; hal::MAX_AXES]; BINS],
        ..StreamCheck::default()
    }));
    let bin_s = args.duration_s * 1.05 / BINS as f64;
    let reader = {
        let (config, check, stop) = (config.clone(), Arc::clone(&check), Arc::clone(&stop));
        std::thread::spawn(move || read_stream(config, check, bin_s, stop))
    };
    let memory = Arc::new(Mutex::new(Vec::new()));
    // The sampler stops before the controller is told to: its last sample is of the
    // running pair, not of one freeing its memory on the way out.
    let sampling = Arc::new(AtomicBool::new(false));
    let sampled_from = Instant::now();
    let sampler = {
        let (memory, stop) = (Arc::clone(&memory), Arc::clone(&sampling));
        std::thread::spawn(move || {
            let t0 = sampled_from;
            while !stop.load(Ordering::Relaxed) {
                let plant = first_child(pid).map_or(-1, rss_kib);
                if let Ok(mut m) = memory.lock() {
                    m.push(MemSample {
                        wall_s: t0.elapsed().as_secs_f64(),
                        controller_kib: rss_kib(pid),
                        plant_sim_kib: plant,
                    });
                }
                std::thread::sleep(Duration::from_millis(250));
            }
        })
    };

    let mut r = PresetReport {
        preset: name.to_owned(),
        sessions: 1,
        ..PresetReport::default()
    };
    let laws: Vec<&str> = config::LawKind::ALL
        .into_iter()
        .filter(|l| (0..axes).all(|j| l.runs_with(&preset.controller.joint[j])))
        .map(config::LawKind::name)
        .collect();
    let mut omega0 = Vec::with_capacity(axes);
    for j in 0..axes {
        let key = format!("controller.joint.{j}.natural_frequency_rad_s");
        let r = param(&params, ParamRequest::GET, &key)?;
        omega0.push(
            r.text()
                .rsplit('=')
                .next()
                .and_then(|v| v.trim().parse::<f64>().ok())
                .ok_or_else(|| format!("get {key}: {}", r.text()))?,
        );
    }
    let mut goal = 0u64;
    let mut sim_s = 0.0;
    let mut segment = 0usize;
    let result = (|| -> Result<(), String> {
        // Ctrl-C or SIGTERM (to this process or its group): the run ends here.
        while sim_s < args.duration_s && !crate::offline::interrupted() {
            // The parameters: the laws in turn, a gain, now and then a bad value.
            let law = laws[segment % laws.len()];
            let set = |assignment: &str| -> Result<ParamResponse, String> {
                param(&params, ParamRequest::SET, assignment).map_err(String::from)
            };
            let a = set(&format!("controller.law={law}"))?;
            if a.result != ParamResponse::OK {
                r.failures
                    .push(format!("set law {law} refused: {}", a.text()));
            }
            r.parameter_sets += 1;
            r.law_switches += 1;
            if segment % 2 == 1 {
                let j = rng.random_range(0..axes);
                let w = omega0[j] * rng.random_range(0.9..1.1);
                let key = format!("controller.joint.{j}.natural_frequency_rad_s");
                let a = set(&format!("{key}={w}"))?;
                r.parameter_sets += 1;
                let back = param(&params, ParamRequest::GET, &key)?;
                let read: Option<f64> = back
                    .text()
                    .rsplit('=')
                    .next()
                    .and_then(|v| v.trim().parse().ok());
                if a.result != ParamResponse::OK || read.is_none_or(|v| (v - w).abs() > 1e-9 * w) {
                    r.failures.push(format!(
                        "set {key}={w}: {} {}; read back {:?}",
                        a.result,
                        a.text(),
                        back.text()
                    ));
                }
            }
            if segment % 5 == 4 {
                let a = set("controller.joint.0.damping_ratio=-1")?;
                if a.result == ParamResponse::OK || !a.text().contains("damping_ratio` = -1") {
                    r.failures.push(format!(
                        "a bad set (damping_ratio = -1) was not refused by name: {}",
                        a.text()
                    ));
                } else {
                    r.refused_as_expected += 1;
                }
            }
            // The motion.
            let plan = trajectory(&preset, &mut rng);
            goal += 1;
            r.trajectories += 1;
            r.waypoints += plan.len() as u64;
            let end = follow(&goals, goal, axes, &plan)?;
            if r.trajectories == 1 {
                r.warm_s = sampled_from.elapsed().as_secs_f64().max(1.0);
            }
            match end.result {
                GoalResponse::SUCCEEDED => r.succeeded += 1,
                // Aborted by a session's end, or refused because none runs: explained
                // below by the supervisor's state.
                GoalResponse::ABORTED | GoalResponse::REFUSED => {}
                _ => r.failures.push(format!(
                    "trajectory {goal}: {} at cycle {}: {}",
                    end.result_name(),
                    end.cycle,
                    end.reason()
                )),
            }
            let mut st = status(&params)?;
            // A goal aborted by its session's end is answered as the session ends; the
            // supervisor's state in the status may come a moment later: wait for it.
            if end.result == GoalResponse::ABORTED {
                let until = Instant::now() + Duration::from_secs(2);
                while st["state"] != "faulted" && Instant::now() < until {
                    std::thread::sleep(Duration::from_millis(5));
                    st = status(&params)?;
                }
            }
            if st["state"] == "faulted" {
                let cycle = st["cycle"].as_u64().unwrap_or(0);
                let cause = st["latched"].as_str().unwrap_or("").to_owned();
                let period_s = preset.controller.period_s;
                let matched = faults.iter_mut().find(|f| {
                    f.met_at_cycle.is_none()
                        && f.ends_with.as_deref().is_some_and(|w| cause.contains(w))
                        && {
                            let at = (f.at_s / period_s).round() as u64;
                            cycle + REACTION_CYCLES >= at && cycle <= at + REACTION_CYCLES
                        }
                });
                match matched {
                    Some(f) => f.met_at_cycle = Some(cycle),
                    None => r.failures.push(format!(
                        "the session ended at cycle {cycle} with no injected fault to explain it: {cause}"
                    )),
                }
                let a = param(&params, ParamRequest::RESET, "")?;
                let b = param(&params, ParamRequest::ENABLE, "")?;
                if a.result != ParamResponse::OK || b.result != ParamResponse::OK {
                    return Err(format!(
                        "after the fault at cycle {cycle}: reset {}, enable {}",
                        a.text(),
                        b.text()
                    ));
                }
                r.sessions += 1;
            } else if end.result != GoalResponse::SUCCEEDED {
                r.failures.push(format!(
                    "trajectory {goal}: {} at cycle {} with the session running: {}",
                    end.result_name(),
                    end.cycle,
                    end.reason()
                ));
            }
            sim_s = status(&params)?["t_s"].as_f64().unwrap_or(sim_s);
            segment += 1;
            let met = faults.iter().filter(|f| f.met_at_cycle.is_some()).count();
            progress.update(
                done_before_s + sim_s.min(args.duration_s),
                &format!(
                    "{name}: {} trajectories, {} sessions, {met} faults met, {} failures",
                    r.trajectories,
                    r.sessions,
                    r.failures.len()
                ),
            );
        }
        Ok(())
    })();
    r.simulated_s = sim_s;
    r.cycles = status(&params)
        .ok()
        .and_then(|s| s["cycle"].as_u64())
        .unwrap_or(0);
    sampling.store(true, Ordering::Relaxed);
    let _ = sampler.join();
    // The end: Ctrl-C is a controlled stop, then the drive disabled.
    let mut pair = pair;
    // SAFETY: kill(2) on our own child's pid.
    unsafe {
        libc::kill(pid as i32, libc::SIGINT);
    }
    let waited = Instant::now();
    let exit = loop {
        match pair.child.try_wait() {
            Ok(Some(s)) => break Some(s),
            Ok(None) if waited.elapsed() < Duration::from_secs(30) => {
                std::thread::sleep(Duration::from_millis(50));
            }
            _ => break None,
        }
    };
    stop.store(true, Ordering::Relaxed);
    let _ = reader.join();
    r.wall_s = began.elapsed().as_secs_f64();
    // Interrupted, a goal under way may end with its controller (Ctrl-C reached it
    // too): not a failure.
    if let Err(e) = result
        && !crate::offline::interrupted()
    {
        r.failures.push(e);
    }
    match exit.and_then(|s| s.code()) {
        Some(130) => {}
        other => r.failures.push(format!(
            "the controller ended with {other:?}, not 130 (interrupted) (see {})",
            log_path.display()
        )),
    }
    // Every session-ending fault whose time came must have been met as documented (a
    // ridden-through one that ended a session is an unexplained end, already a failure).
    for f in &faults {
        if let (Some(w), None) = (&f.ends_with, f.met_at_cycle)
            && f.at_s + f.duration_s + 1.0 <= sim_s
        {
            r.failures.push(format!(
                "{} on axis {} at {} s did not end the session with \"{w}\" within {REACTION_CYCLES} cycles",
                f.kind, f.axis, f.at_s
            ));
        }
    }
    r.faults = faults;
    let summary: serde_json::Value = std::fs::read_to_string(&summary_path)
        .ok()
        .and_then(|s| serde_json::from_str(&s).ok())
        .unwrap_or_default();
    let service = &summary["service"];
    if service["state_stream"]["send_failed"].as_u64().unwrap_or(1) != 0 {
        r.failures.push(format!(
            "state stream sends failed: {}",
            service["state_stream"]
        ));
    }
    if service["commands"]["lost_events"].as_u64().unwrap_or(1) != 0 {
        r.failures
            .push(format!("command events lost: {}", service["commands"]));
    }
    if service["sessions"].as_u64() != Some(r.sessions) {
        r.failures.push(format!(
            "the controller counts {} sessions, the soak opened {}",
            service["sessions"], r.sessions
        ));
    }
    r.summary = summary;
    r.stream = check.lock().map(|c| c.clone()).unwrap_or_default();
    if r.stream.non_finite > 0 || r.stream.out_of_order > 0 {
        r.failures.push(format!(
            "state stream: {} non-finite, {} out-of-order samples",
            r.stream.non_finite, r.stream.out_of_order
        ));
    }
    if r.stream.samples == 0 {
        r.failures.push("no state sample was read".into());
    }
    r.max_abs_error = (0..axes)
        .map(|j| r.stream.envelope.iter().map(|b| b[j]).fold(0.0, f64::max))
        .collect();
    r.memory = memory.lock().map(|m| m.clone()).unwrap_or_default();
    let steady = steady(&r.memory, r.warm_s);
    match (steady.first(), steady.last()) {
        (Some(a), Some(b)) if steady.len() >= 2 => {
            for (what, x, y) in [
                ("controller", a.controller_kib, b.controller_kib),
                ("plant-sim", a.plant_sim_kib, b.plant_sim_kib),
            ] {
                if (y - x).abs() > 1024 {
                    r.failures
                        .push(format!("{what} resident memory went from {x} to {y} KiB"));
                }
            }
        }
        _ => r.failures.push(format!(
            "too short to sample memory twice after the first trajectory ({:.1} s in)",
            r.warm_s
        )),
    }
    Ok(r)
}

fn figures(out: &Path, reports: &[PresetReport], bin_s: f64) -> Result<Vec<String>, String> {
    use plotters::prelude::*;
    let mut files = Vec::new();
    let colours = [RED, BLUE, GREEN, MAGENTA, CYAN, BLACK];
    for r in reports {
        let file = format!("errors-{}.svg", r.preset);
        let path = out.join(&file);
        let joints = r.max_abs_error.len();
        // From a decade below the smallest bin's largest error to twice the largest.
        let smallest = r
            .stream
            .envelope
            .iter()
            .flat_map(|b| b[..joints].iter().copied())
            .filter(|e| *e > 0.0)
            .fold(f64::INFINITY, f64::min);
        let floor = if smallest.is_finite() {
            10f64.powf(smallest.log10().floor() - 1.0)
        } else {
            1e-9
        };
        let top = r.max_abs_error.iter().copied().fold(floor * 10.0, f64::max) * 2.0;
        let root = SVGBackend::new(&path, (900, 360)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!(
                    "{}: largest |e| per {:.0} s of the soak (state stream)",
                    r.preset, bin_s
                ),
                ("sans-serif", 16),
            )
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(70)
            .build_cartesian_2d(0f64..r.simulated_s.max(1.0), (floor..top).log_scale())
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("simulated time, s (grey: a fault injected)")
            .y_desc("|θd − θ|, rad or m")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_label_formatter(&|y| format!("{y:.0e}"))
            .draw()
            .map_err(|e| e.to_string())?;
        for f in &r.faults {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(f.at_s, floor), (f.at_s, top)],
                    BLACK.mix(0.4),
                )))
                .map_err(|e| e.to_string())?;
        }
        for j in 0..joints {
            let names = r.summary["joints"][j]["name"]
                .as_str()
                .unwrap_or("joint")
                .to_owned();
            let c = colours[j % colours.len()];
            chart
                .draw_series(LineSeries::new(
                    r.stream
                        .envelope
                        .iter()
                        .enumerate()
                        .filter(|(k, _)| (*k as f64) * bin_s <= r.simulated_s)
                        .map(|(k, b)| ((k as f64 + 0.5) * bin_s, b[j].max(floor))),
                    c,
                ))
                .map_err(|e| e.to_string())?
                .label(names)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
        files.push(file);
    }
    let file = "memory.svg".to_owned();
    let path = out.join(&file);
    let t_max = reports
        .iter()
        .flat_map(|r| r.memory.last().map(|m| m.wall_s))
        .fold(1.0, f64::max);
    let kib_max = reports
        .iter()
        .flat_map(|r| {
            r.memory
                .iter()
                .map(|m| m.controller_kib.max(m.plant_sim_kib))
        })
        .fold(1024, i64::max) as f64
        * 1.1
        / 1024.0;
    let root = SVGBackend::new(&path, (900, 360)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let mut chart = ChartBuilder::on(&root)
        .caption("Resident memory through the soak", ("sans-serif", 16))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(0f64..t_max, 0f64..kib_max)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("wall time of the preset's run, s")
        .y_desc("MiB")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .draw()
        .map_err(|e| e.to_string())?;
    for (k, r) in reports.iter().enumerate() {
        for (what, pick, c) in [
            ("controller", 0, colours[(2 * k) % colours.len()]),
            ("plant-sim", 1, colours[(2 * k + 1) % colours.len()]),
        ] {
            chart
                .draw_series(LineSeries::new(
                    r.memory
                        .iter()
                        .filter(|m| m.controller_kib > 0 && m.plant_sim_kib > 0)
                        .map(|m| {
                            let kib = if pick == 0 {
                                m.controller_kib
                            } else {
                                m.plant_sim_kib
                            };
                            (m.wall_s, kib as f64 / 1024.0)
                        }),
                    c,
                ))
                .map_err(|e| e.to_string())?
                .label(format!("{} {what}", r.preset))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(|e| e.to_string())?;
    root.present().map_err(|e| e.to_string())?;
    files.push(file);
    Ok(files)
}

fn markdown(args: &Args, reports: &[PresetReport], files: &[String], wall_s: f64) -> String {
    use std::fmt::Write as _;
    let failures: usize = reports.iter().map(|r| r.failures.len()).sum();
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Soak: {} of {:.0} simulated s each, over iceoryx2 in lockstep\n",
        args.presets.join(", "),
        args.duration_s
    );
    let _ = writeln!(
        md,
        "Seed {}, {} faults per preset, {wall_s:.0} s of wall time. Result: **{}**.\n",
        args.seed,
        args.faults,
        if crate::offline::interrupted() {
            let ran: f64 = reports.iter().map(|r| r.simulated_s).sum();
            format!(
                "INTERRUPTED (Ctrl-C or SIGTERM) after {ran:.0} of {:.0} simulated s, {failures} failed checks in what ran",
                args.duration_s * args.presets.len() as f64
            )
        } else if failures == 0 {
            "PASS".to_owned()
        } else {
            format!("FAIL ({failures})")
        }
    );
    let _ = writeln!(
        md,
        "| preset | simulated s | wall s | × real time | cycles | trajectories (succeeded) | sets (bad, refused) | sessions | faults met | stream samples read (missed) | max \\|e\\| per joint | resident KiB, controller / plant-sim (first → last) |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in reports {
        let steady = steady(&r.memory, r.warm_s);
        let mem = match (steady.first(), steady.last()) {
            (Some(a), Some(b)) => format!(
                "{} → {} / {} → {}",
                a.controller_kib, b.controller_kib, a.plant_sim_kib, b.plant_sim_kib
            ),
            _ => "–".into(),
        };
        let met = r
            .faults
            .iter()
            .filter(|f| f.ends_with.is_none() || f.met_at_cycle.is_some())
            .count();
        let _ = writeln!(
            md,
            "| {} | {:.0} | {:.1} | {:.0} | {} | {} ({}) | {} ({}) | {} | {met} of {} | {} ({}) | {} | {mem} |",
            r.preset,
            r.simulated_s,
            r.wall_s,
            r.simulated_s / r.wall_s.max(1e-9),
            r.cycles,
            r.trajectories,
            r.succeeded,
            r.parameter_sets,
            r.refused_as_expected,
            r.sessions,
            r.faults.len(),
            r.stream.samples,
            r.stream.missed,
            r.max_abs_error
                .iter()
                .map(|e| format!("{e:.3e}"))
                .collect::<Vec<_>>()
                .join(" / "),
        );
    }
    let _ = writeln!(md, "\n## Faults injected\n");
    let _ = writeln!(md, "| preset | kind | axis | at, s | expected | met |");
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    for r in reports {
        for f in &r.faults {
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {} | {} |",
                r.preset,
                f.kind,
                f.axis,
                f.at_s,
                f.ends_with
                    .as_deref()
                    .map_or("ridden through".to_owned(), |w| format!(
                        "session ends: \"{w}\""
                    )),
                match (f.ends_with.is_some(), f.met_at_cycle) {
                    (true, Some(c)) => format!("ended at cycle {c}"),
                    (true, None) => "NOT MET".to_owned(),
                    (false, _) => "no session end".to_owned(),
                }
            );
        }
    }
    let _ = writeln!(md);
    for f in files {
        let _ = writeln!(md, "![{f}]({f})\n");
    }
    for r in reports {
        for x in &r.failures {
            let _ = writeln!(md, "- FAIL ({}): {x}", r.preset);
        }
    }
    md
}

/// Runs the soak; 0 when every check held, 1 otherwise.
pub fn run(args: &Args) -> Result<u8, String> {
    if !(args.duration_s.is_finite() && args.duration_s >= 30.0 && args.duration_s <= 86_400.0) {
        return Err(format!(
            "duration {} s: must be in [30, 86400] simulated seconds per preset",
            args.duration_s
        ));
    }
    if !(args.every_s.is_finite() && args.every_s > 0.0) {
        return Err(format!("--every-s {}: must be positive", args.every_s));
    }
    if !args.controller.is_file() {
        return Err(format!(
            "{}: no controller executable there (--controller PATH)",
            args.controller.display()
        ));
    }
    std::fs::create_dir_all(&args.out).map_err(|e| format!("{}: {e}", args.out.display()))?;
    crate::offline::watch_interrupt();
    let began = Instant::now();
    let mut progress = Progress::new(args.duration_s * args.presets.len() as f64, args.every_s);
    let mut reports = Vec::new();
    for (k, name) in args.presets.iter().enumerate() {
        let r = run_preset(args, name, k, &mut progress, args.duration_s * k as f64)?;
        reports.push(r);
        if crate::offline::interrupted() {
            break;
        }
    }
    let interrupted = crate::offline::interrupted();
    progress.finish();
    let wall_s = began.elapsed().as_secs_f64();
    let bin_s = args.duration_s * 1.05 / BINS as f64;
    let files = figures(&args.out, &reports, bin_s)?;
    let json = serde_json::json!({
        "presets": args.presets, "simulated_s_per_preset": args.duration_s, "seed": args.seed,
        "faults_per_preset": args.faults, "wall_s": wall_s,
        "reaction_cycles": REACTION_CYCLES, "runs": reports, "interrupted": interrupted,
    });
    let write = |file: &str, text: String| {
        let p = args.out.join(file);
        std::fs::write(&p, text).map_err(|e| format!("{}: {e}", p.display()))
    };
    write(
        "report.json",
        serde_json::to_string_pretty(&json).map_err(|e| e.to_string())?,
    )?;
    write("report.md", markdown(args, &reports, &files, wall_s))?;
    let failures: Vec<String> = reports
        .iter()
        .flat_map(|r| r.failures.iter().map(move |f| format!("{}: {f}", r.preset)))
        .collect();
    for r in &reports {
        eprintln!(
            "soak {}: {:.0} simulated s in {:.1} s, {} cycles, {} trajectories ({} succeeded), {} sessions, {} faults, {} state samples read ({} missed)",
            r.preset,
            r.simulated_s,
            r.wall_s,
            r.cycles,
            r.trajectories,
            r.succeeded,
            r.sessions,
            r.faults.len(),
            r.stream.samples,
            r.stream.missed
        );
    }
    eprintln!("report: {}", args.out.join("report.md").display());
    if interrupted {
        eprintln!("INTERRUPTED (Ctrl-C or SIGTERM): the report covers what ran");
        for f in &failures {
            eprintln!("failed before the interrupt: {f}");
        }
        Ok(130)
    } else if failures.is_empty() {
        eprintln!("OK: every check held");
        Ok(0)
    } else {
        for f in &failures {
            eprintln!("FAIL: {f}");
        }
        Ok(1)
    }
}
