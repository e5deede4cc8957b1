//! Shared helpers for the integration tests in this folder.

use config::{Preset, Source};

/// Loads an embedded preset with overrides, panicking with the error text.
pub fn preset(name: &str, overrides: &[&str]) -> Preset {
    let source = Source::embedded(name).unwrap_or_else(|| panic!("no embedded preset {name}"));
    let overrides: Vec<String> = overrides.iter().map(|s| (*s).to_owned()).collect();
    config::load(&source, &overrides).unwrap_or_else(|e| panic!("{e}"))
}
