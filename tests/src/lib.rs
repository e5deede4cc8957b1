//! Shared helpers for the integration tests in this folder.

pub mod bins;
pub mod rig;

pub mod counting;

use config::{Preset, Source};
use controller::cycle::{Controller, CycleRecord, NoClock, TrackingStats};
use hal::InProcess;
use plant_sim::SimPlant;

/// Loads an embedded preset with overrides, panicking with the error text.
pub fn preset(name: &str, overrides: &[&str]) -> Preset {
    let source = Source::embedded(name).unwrap_or_else(|| panic!("no embedded preset {name}"));
    let overrides: Vec<String> = overrides.iter().map(|s| (*s).to_owned()).collect();
    config::load(&source, &overrides).unwrap_or_else(|e| panic!("{e}"))
}

/// A connected controller on the in-process simulator of the preset (no watchdog).
pub fn in_process(preset: &Preset) -> Controller<InProcess<SimPlant>> {
    let server = SimPlant::server(preset, None).expect("simulated drive");
    Controller::connect(preset, InProcess::new(server)).unwrap_or_else(|e| panic!("{e}"))
}

/// Runs the preset's full duration in-process; returns the stats and every record.
pub fn run_in_process(preset: &Preset) -> (TrackingStats, Vec<CycleRecord>) {
    let mut ctl = in_process(preset);
    let cycles = (preset.controller.duration_s / preset.controller.period_s).round() as usize;
    let mut records = Vec::with_capacity(cycles);
    for _ in 0..cycles {
        records.push(ctl.cycle(&NoClock).expect("cycle"));
    }
    (*ctl.stats(), records)
}

/// Maximum absolute error of joint 0 from a run of `name` with `overrides`.
pub fn max_error(name: &str, overrides: &[&str]) -> f64 {
    run_in_process(&preset(name, overrides)).0.joint[0].max_abs_error
}

/// A run's `--summary-json` file, parsed.
pub fn summary_json(path: &std::path::Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: summary: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: JSON: {e}", path.display()))
}
