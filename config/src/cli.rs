//! The command-line arguments every binary shares to select and adjust a preset, so
//! that the controller and plant-sim (and a user's drive process) read presets alike.

use std::path::PathBuf;

use crate::tunable::Tunable;
use crate::{ConfigError, EMBEDDED, Preset};

/// Which preset, and how to adjust it. Flatten into a binary's clap parser.
#[derive(Debug, Clone, clap::Args)]
pub struct PresetArgs {
    /// Preset file (TOML). Without it, the embedded preset named by --preset.
    #[arg(long, value_name = "PATH", conflicts_with = "preset")]
    pub config: Option<PathBuf>,
    /// Embedded preset to use when --config is not given.
    #[arg(long, default_value = "pendulum", value_parser = embedded_names())]
    pub preset: String,
    /// Override any preset key, validated like the file: --set controller.joint.0.mbar=0.5
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Timing mode (overrides runtime.mode).
    #[arg(long, value_parser = ["lockstep", "realtime"])]
    pub mode: Option<String>,
    /// Prefix of the shared-memory service names (overrides runtime.service_prefix).
    #[arg(long, value_name = "PREFIX")]
    pub service_prefix: Option<String>,
}

fn embedded_names() -> clap::builder::PossibleValuesParser {
    clap::builder::PossibleValuesParser::new(EMBEDDED.map(|(n, _)| n))
}

impl PresetArgs {
    /// Loads and validates the selected preset: `extra` overrides (a binary's own flags)
    /// first, then --mode and --service-prefix, then every --set in order.
    pub fn load(&self, extra: &[String]) -> Result<Preset, ConfigError> {
        crate::load_selected(self.config.as_deref(), &self.preset, &self.overrides(extra))
    }

    /// The selected preset as a running controller tunes it online ([`Tunable`]), loaded
    /// as [`load`](Self::load) loads it.
    pub fn tunable(&self, extra: &[String]) -> Result<Tunable, ConfigError> {
        let source = crate::select(self.config.as_deref(), &self.preset)?;
        Tunable::new(source, self.overrides(extra))
    }

    fn overrides(&self, extra: &[String]) -> Vec<String> {
        let mut overrides = extra.to_vec();
        for (key, value) in [
            ("runtime.mode", &self.mode),
            ("runtime.service_prefix", &self.service_prefix),
        ] {
            if let Some(v) = value {
                overrides.push(crate::string_override(key, v));
            }
        }
        overrides.extend(self.set.iter().cloned());
        overrides
    }
}
