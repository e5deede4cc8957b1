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

/// A `--law` flag's parser, from the one table of the laws ([`crate::LawKind`]): the
/// name, checked and listed in `--help`, as the override of `controller.law` takes it.
pub fn law_names() -> impl clap::builder::TypedValueParser<Value = String> {
    use clap::builder::TypedValueParser as _;
    clap::builder::EnumValueParser::<crate::LawKind>::new().map(|l| l.name().to_owned())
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

/// The process' log, as every binary of the project sets it up: to stderr, filtered by
/// `RUST_LOG` (default `default_filter`, for example `info`); `TDC_LOG_FORMAT=json` writes one JSON object a line,
/// `text` (the default) colours only on a terminal and never with `NO_COLOR` set.
/// `Err` names a bad `TDC_LOG_FORMAT` and what is allowed.
pub fn init_logging(default_filter: &str) -> Result<(), String> {
    let builder = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter)),
        )
        .with_writer(std::io::stderr);
    match std::env::var("TDC_LOG_FORMAT").as_deref() {
        Ok("json") => builder.json().init(),
        Ok("text") | Err(std::env::VarError::NotPresent) => {
            use std::io::IsTerminal as _;
            let colour = std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none();
            builder.with_ansi(colour).init();
        }
        Ok(other) => {
            return Err(format!(
                "TDC_LOG_FORMAT={other:?}: must be \"text\" or \"json\""
            ));
        }
        Err(e) => return Err(format!("TDC_LOG_FORMAT: {e}")),
    }
    Ok(())
}

/// How a drive process serves (plant-sim, ecat-drive). Flatten into its clap parser.
#[derive(Debug, Clone, clap::Args)]
pub struct DriveProcessArgs {
    /// Watchdog: with no fresh command for this long while enabled, hold the safe
    /// output and report the watchdog fault. 0 disables it. Default: the preset's
    /// runtime.watchdog_ms (50 ms) in real time, none in lockstep (where time passes
    /// only with commands).
    #[arg(long, value_name = "MS", allow_negative_numbers = true)]
    pub watchdog_ms: Option<f64>,
    /// Busy-poll this long for the next command before blocking, µs (lockstep).
    #[arg(long, value_name = "US", default_value_t = 100)]
    pub spin_us: u64,
    /// Real time: wake this long before the next command is due and poll, µs (the
    /// CPU this costs per cycle is logged at the end as poll_us_per_command).
    #[arg(long, value_name = "US", default_value_t = 200)]
    pub wake_early_us: u64,
}

impl DriveProcessArgs {
    /// The watchdog, s (`None`: off), from --watchdog-ms or the preset; `Err` names a
    /// bad --watchdog-ms and what is allowed.
    pub fn watchdog_s(&self, preset: &Preset) -> Result<Option<f64>, String> {
        let realtime = preset.runtime.mode == crate::runtime::Mode::Realtime;
        match self.watchdog_ms {
            Some(ms) if !(ms.is_finite() && (0.0..=60_000.0).contains(&ms)) => Err(format!(
                "--watchdog-ms {ms}: must be a finite number of ms, 0 to 60000"
            )),
            Some(0.0) => Ok(None),
            Some(ms) => Ok(Some(ms / 1000.0)),
            None if realtime => Ok(preset.runtime.watchdog_s),
            None => Ok(None),
        }
    }
}

/// The exit code of a usage error (a mistyped flag, a bad value): sysexits' `EX_USAGE`,
/// apart from every code a run's ending or a goal's result uses.
pub const EXIT_USAGE: u8 = 64;

/// Parses the process' command line as every binary of the project does. A usage error
/// prints clap's message and exits [`EXIT_USAGE`]; `--help` and `--version` print and
/// exit 0. With `TDC_CHECK_ARGS` set in the environment, a command line that parses
/// exits 0 at once: the test of the docs' commands uses it to check every command the
/// docs tell a user to type, without running it.
pub fn parse<C: clap::Parser>() -> C {
    match C::try_parse() {
        Ok(_) if std::env::var_os("TDC_CHECK_ARGS").is_some() => std::process::exit(0),
        Ok(cli) => cli,
        Err(e) => {
            let usage = e.use_stderr();
            // Printing can fail only on a closed stream; the exit code says it all.
            let _ = e.print();
            std::process::exit(if usage { i32::from(EXIT_USAGE) } else { 0 })
        }
    }
}
