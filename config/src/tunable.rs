//! The preset of a running controller, as parameters set online see it: the same
//! source and `--set` overrides it started from, each online `set` one more override,
//! validated by the same path as the command line (so a refusal reads as `--set`'s).
//! Only the control law, its gains and the motion envelope may change while the drive
//! runs; what the drive agreed at the handshake, the plant and the run's timing may not.

use crate::{ConfigError, Preset, Source};

/// Keys a running controller takes, as patterns (`N`: a joint index).
pub const ONLINE_KEYS: &str = "controller.law, controller.lowpass_cutoff_rad_s, \
     controller.goal_time_s, controller.setpoint_timeout_s, controller.tde_watch_window_s, \
     controller.tde_watch_fraction, \
     controller.joint.N.<gain or envelope key>";

/// A running controller's effective preset and how it got there.
#[derive(Debug, Clone)]
pub struct Tunable {
    source: Source,
    overrides: Vec<String>,
    preset: Preset,
    sets: u64,
}

/// `a.b[2].c` and `a.b.2.c` alike, as dotted parts.
fn parts(key: &str) -> Vec<String> {
    key.trim()
        .replace('[', ".")
        .replace(']', "")
        .split('.')
        .map(str::to_owned)
        .collect()
}

impl Tunable {
    /// Loads `source` with `overrides`, as the command line does.
    pub fn new(source: Source, overrides: Vec<String>) -> Result<Self, ConfigError> {
        let preset = crate::load(&source, &overrides)?;
        Ok(Self {
            source,
            overrides,
            preset,
            sets: 0,
        })
    }

    /// The effective preset.
    pub fn preset(&self) -> &Preset {
        &self.preset
    }

    /// The overrides in effect: the command line's, then every online set.
    pub fn overrides(&self) -> &[String] {
        &self.overrides
    }

    /// Online sets taken so far.
    pub fn sets(&self) -> u64 {
        self.sets
    }

    /// Where the preset came from (a path or `<embedded NAME>`), as errors name it.
    pub fn label(&self) -> &str {
        &self.source.label
    }

    /// The effective preset as TOML: the source with every override applied.
    pub fn text(&self) -> String {
        let mut root = toml::Value::Table(
            toml::from_str::<toml::Table>(&self.source.text).unwrap_or_default(),
        );
        for arg in &self.overrides {
            let _ = crate::apply_override(&mut root, arg);
        }
        toml::to_string(&root).unwrap_or_default()
    }

    /// SHA-256 of [`text`](Self::text), its first 8 bytes in hex: two controllers with
    /// the same digest run the same preset.
    pub fn digest(&self) -> String {
        use sha2::Digest as _;
        let hash = sha2::Sha256::digest(self.text().as_bytes());
        hash[..8].iter().map(|b| format!("{b:02x}")).collect()
    }

    /// The effective value of `key`: what validation made of it (defaults included)
    /// for the online keys, else the value in the preset's TOML.
    pub fn get(&self, key: &str) -> Result<String, ConfigError> {
        let err = |message: String| ConfigError::Override {
            arg: key.to_owned(),
            message,
        };
        let p = parts(key);
        let c = &self.preset.controller;
        let number = |x: f64| format!("{x:?}");
        let effective = match p.iter().map(String::as_str).collect::<Vec<_>>().as_slice() {
            ["controller", "law"] => Some(format!("\"{}\"", c.law.name())),
            ["controller", "goal_time_s"] => Some(number(c.goal_time_s)),
            ["controller", "setpoint_timeout_s"] => Some(number(c.setpoint_timeout_s)),
            ["controller", "tde_watch_window_s"] => {
                Some(number(c.tde_watch.window as f64 * c.period_s))
            }
            ["controller", "tde_watch_fraction"] => Some(number(c.tde_watch.fraction)),
            ["controller", "lowpass_cutoff_rad_s"] => Some(match c.lowpass_cutoff_rad_s {
                Some(l) => number(l),
                None => "none (no low-pass)".to_owned(),
            }),
            ["controller", "joint", n, field] => {
                let i: usize = n
                    .parse()
                    .ok()
                    .filter(|i| *i < self.preset.axes())
                    .ok_or_else(|| {
                        err(format!(
                            "`controller.joint.{n}`: must be a joint index 0 to {}",
                            self.preset.axes() - 1
                        ))
                    })?;
                let (g, e) = (&c.joint[i], &c.envelope[i]);
                match *field {
                    "mbar" => Some(g.mbar),
                    "k_ge_per_s" => Some(g.k_ge),
                    "k_sa" => Some(g.k_sa),
                    "phi" => Some(g.phi),
                    "mbar_stick" => Some(g.mbar_stick),
                    "stick_band_counts" => {
                        Some(g.stick_band / self.preset.drive.axis[i].encoder.resolution())
                    }
                    "stick_window_periods" => Some(g.stick_window as f64),
                    "ntsm_beta" => Some(g.ntsm.beta),
                    "ntsm_gamma" => Some(g.ntsm.gamma),
                    "ntsm_k" => Some(g.ntsm.k),
                    "ntsm_phi" => Some(g.ntsm.phi),
                    "position_min" => Some(e.position_min),
                    "position_max" => Some(e.position_max),
                    "velocity_max" => Some(e.velocity_max),
                    "acceleration_max" => Some(e.acceleration_max),
                    "following_error_max" => Some(e.following_error_max),
                    "command_slew_per_s" => Some(e.command_slew_per_s),
                    "feedback_step_max" => Some(e.feedback_step_max),
                    "path_tolerance" => Some(e.path_tolerance),
                    "goal_tolerance" => Some(e.goal_tolerance),
                    _ => None,
                }
                .map(number)
            }
            _ => None,
        };
        if let Some(v) = effective {
            return Ok(v);
        }
        let root = toml::Value::Table(
            toml::from_str::<toml::Table>(&self.text()).map_err(|e| err(e.to_string()))?,
        );
        let mut node = &root;
        for part in &p {
            node = match node {
                toml::Value::Table(t) => t.get(part.as_str()),
                toml::Value::Array(a) => part.parse::<usize>().ok().and_then(|i| a.get(i)),
                _ => None,
            }
            .ok_or_else(|| err(format!("`{}` is not a key of the preset", key.trim())))?;
        }
        Ok(node.to_string())
    }

    /// Applies `arg` (`key=value`) as one more `--set`, validated the same way; only
    /// [`ONLINE_KEYS`] are taken. Returns the new preset; on refusal nothing changed.
    pub fn set(&mut self, arg: &str) -> Result<&Preset, ConfigError> {
        let err = |message: String| ConfigError::Override {
            arg: arg.to_owned(),
            message,
        };
        let Some((key, _)) = arg.split_once('=') else {
            return Err(err("expected key=value".into()));
        };
        let p = parts(key);
        let online = matches!(
            p.iter().map(String::as_str).collect::<Vec<_>>().as_slice(),
            [
                "controller",
                "law"
                    | "lowpass_cutoff_rad_s"
                    | "goal_time_s"
                    | "setpoint_timeout_s"
                    | "tde_watch_window_s"
                    | "tde_watch_fraction"
            ] | ["controller", "joint", _, _]
        );
        if !online {
            // A key the schema does not know is refused as unknown (as `--set` is).
            let mut with = self.overrides.clone();
            with.push(arg.to_owned());
            crate::load(&self.source, &with)?;
            return Err(err(format!(
                "`{}` cannot change while the controller runs (the drive agreed it at the \
                 handshake, or it shapes the run): restart with --set; online: {ONLINE_KEYS}",
                key.trim()
            )));
        }
        // One override per key: a set supersedes every earlier override of the same key
        // (which it would anyway, applied after them), so that a long-running service's
        // overrides stay as many as the keys ever set, not the sets made.
        let same = |o: &String| o.split_once('=').is_some_and(|(k, _)| parts(k) == p);
        let mut overrides: Vec<String> = self
            .overrides
            .iter()
            .filter(|o| !same(o))
            .cloned()
            .collect();
        overrides.push(arg.to_owned());
        let preset = crate::load(&self.source, &overrides)?;
        let (old, new) = (&self.preset, &preset);
        let same_run = old.drive == new.drive
            && old.plant == new.plant
            && old.trajectory == new.trajectory
            && old.runtime == new.runtime
            && old.controller.period_s == new.controller.period_s
            && old.controller.duration_s == new.controller.duration_s
            && old.controller.evaluate_from_s == new.controller.evaluate_from_s;
        if !same_run {
            return Err(err(
                "changes more than the law, its gains and the envelope: restart with --set".into(),
            ));
        }
        self.overrides = overrides;
        self.preset = preset;
        self.sets += 1;
        Ok(&self.preset)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arm() -> Tunable {
        Tunable::new(Source::embedded("faraman-at2").unwrap(), Vec::new()).unwrap()
    }

    #[test]
    fn a_set_is_validated_as_the_command_line_validates_it() {
        let mut t = arm();
        let before = *t.preset();
        let online = t.set("controller.joint.0.mbar=-1").unwrap_err().to_string();
        let cli = crate::load(
            &Source::embedded("faraman-at2").unwrap(),
            &["controller.joint.0.mbar=-1".into()],
        )
        .unwrap_err()
        .to_string();
        assert_eq!(online, cli);
        assert_eq!(*t.preset(), before, "a refused set changes nothing");
        assert_eq!(t.sets(), 0);
    }

    #[test]
    fn only_the_law_gains_and_envelope_change_online() {
        let mut t = arm();
        let e = t.set("drive.axis.0.encoder_lines=1024").unwrap_err();
        assert!(
            e.to_string()
                .contains("cannot change while the controller runs"),
            "{e}"
        );
        // A key that does not exist is named as unknown, not as fixed while running.
        for key in ["controller.nope", "drive.nope", "nope"] {
            let e = t.set(&format!("{key}=1")).unwrap_err().to_string();
            assert!(!e.contains("cannot change while"), "{e}");
            assert!(e.contains("nope"), "{e}");
        }
        let d0 = t.digest();
        let mbar = t.preset().controller.joint[1].mbar;
        t.set("controller.joint[1].mbar=0.03").unwrap();
        assert_eq!(t.preset().controller.joint[1].mbar, 0.03);
        assert_ne!(mbar, 0.03);
        assert_eq!(t.get("controller.joint.1.mbar").unwrap(), "0.03");
        assert_ne!(t.digest(), d0, "the digest follows the effective preset");
        t.set("controller.law=tdc").unwrap();
        assert_eq!(t.get("controller.law").unwrap(), "\"tdc\"");
        assert_eq!(t.sets(), 2);
    }

    #[test]
    fn get_gives_effective_defaults_and_names_unknown_keys() {
        let t = arm();
        let fe = t.preset().controller.envelope[0].path_tolerance;
        assert_eq!(
            t.get("controller.joint.0.path_tolerance").unwrap(),
            format!("{fe:?}")
        );
        assert!(t.get("controller.period_s").is_ok());
        let e = t.get("controller.nope").unwrap_err().to_string();
        assert!(e.contains("`controller.nope` is not a key"), "{e}");
        let e = t.get("controller.joint.9.mbar").unwrap_err().to_string();
        assert!(e.contains("joint index 0 to 2"), "{e}");
    }

    #[test]
    fn sets_of_one_key_keep_one_override_and_the_same_preset() {
        // A service set 10 000 times holds one override per key, not per set; the
        // effective preset is what applying every set in turn gives.
        let mut t = Tunable::new(
            Source::embedded("faraman-at2").unwrap(),
            vec!["controller.joint.2.mbar=0.02".into()],
        )
        .unwrap();
        for k in 0..10_000 {
            let w = 9.0 + f64::from(k % 7);
            t.set(&format!("controller.joint.1.natural_frequency_rad_s={w}"))
                .unwrap();
            if k % 3 == 0 {
                t.set("controller.law=tdc").unwrap();
            }
        }
        t.set("controller.joint[1].natural_frequency_rad_s=11")
            .unwrap();
        assert_eq!(t.sets(), 10_001 + 3_334);
        assert_eq!(
            t.overrides(),
            [
                "controller.joint.2.mbar=0.02",
                "controller.law=tdc",
                "controller.joint[1].natural_frequency_rad_s=11"
            ]
        );
        let all = crate::load(
            &Source::embedded("faraman-at2").unwrap(),
            &[
                "controller.joint.2.mbar=0.02".into(),
                "controller.joint.1.natural_frequency_rad_s=15".into(),
                "controller.law=tdc".into(),
                "controller.joint.1.natural_frequency_rad_s=11".into(),
            ],
        )
        .unwrap();
        assert_eq!(*t.preset(), all);
    }
}
