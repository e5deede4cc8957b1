//! A mock drive, like ros2_control's mock hardware: no physics, any axis
//! configuration. Each axis' position follows `gain × command` through a first-order
//! lag of time constant `lag_s` (0: at once), and is reported in the counts of the
//! encoder agreed at the handshake. Commands beyond the agreed limit are clamped.
//!
//! It proves the drive API on something that is not a simulator of the paper's plants,
//! and gives a drive-I/O author a drive to test a controller set-up against.

use crate::device::{DeviceError, DriveDevice, Written};
use crate::encoder::EncoderSpec;
use crate::message::{DriveConfig, Faults, MAX_AXES};

/// Settings of a [`MockDrive`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MockSettings {
    /// Position (rad or m) per command unit at steady state.
    pub gain: f64,
    /// Time constant of the lag, s (0: the position follows at once).
    pub lag_s: f64,
}

impl Default for MockSettings {
    fn default() -> Self {
        Self {
            gain: 0.01,
            lag_s: 0.01,
        }
    }
}

/// See the module docs.
#[derive(Debug, Clone)]
pub struct MockDrive {
    settings: MockSettings,
    axes: usize,
    encoder: [EncoderSpec; MAX_AXES],
    limit: [f64; MAX_AXES],
    output: [f64; MAX_AXES],
    position: [f64; MAX_AXES],
    time_ns: u64,
}

impl MockDrive {
    pub fn new(settings: MockSettings) -> Self {
        Self {
            settings,
            axes: 0,
            encoder: [EncoderSpec::linear(1.0); MAX_AXES],
            limit: [0.0; MAX_AXES],
            output: [0.0; MAX_AXES],
            position: [0.0; MAX_AXES],
            time_ns: 0,
        }
    }

    /// Mirrored positions (rad or m).
    pub fn position(&self) -> &[f64] {
        &self.position[..self.axes]
    }

    fn run_to(&mut self, at_ns: u64) {
        if at_ns <= self.time_ns {
            return;
        }
        let dt = (at_ns - self.time_ns) as f64 * 1e-9;
        self.time_ns = at_ns;
        let keep = if self.settings.lag_s > 0.0 {
            (-dt / self.settings.lag_s).exp()
        } else {
            0.0
        };
        for i in 0..self.axes {
            let target = self.settings.gain * self.output[i];
            self.position[i] = target + (self.position[i] - target) * keep;
        }
    }
}

impl DriveDevice for MockDrive {
    fn configure(&mut self, config: &DriveConfig) -> Result<(), DeviceError> {
        self.axes = config.axes as usize;
        for (i, a) in config.axes().iter().enumerate() {
            self.encoder[i] = a.encoder_spec();
            self.limit[i] = a.command_limit;
        }
        self.output = [0.0; MAX_AXES];
        Ok(())
    }

    fn deactivate(&mut self) -> Result<(), DeviceError> {
        self.output = [0.0; MAX_AXES];
        Ok(())
    }

    fn safe_stop(&mut self, _reason: Faults, at_ns: u64) {
        self.run_to(at_ns);
        self.output = [0.0; MAX_AXES];
    }

    fn write(&mut self, output: &[f64], at_ns: u64) -> Result<Written, DeviceError> {
        self.run_to(at_ns);
        let mut limited = false;
        for (i, &u) in output.iter().enumerate().take(self.axes) {
            self.output[i] = u.clamp(-self.limit[i], self.limit[i]);
            limited |= self.output[i] != u;
        }
        Ok(Written { limited })
    }

    fn read(&mut self, counts: &mut [u32], at_ns: u64) -> Result<(), DeviceError> {
        self.run_to(at_ns);
        for (i, c) in counts.iter_mut().enumerate().take(self.axes) {
            let spec = &self.encoder[i];
            *c = spec.raw_of(spec.counts_at(self.position[i]));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::handshake::tests::rotary;

    #[test]
    fn the_position_follows_the_command_through_the_lag() {
        let mut m = MockDrive::new(MockSettings {
            gain: 0.01,
            lag_s: 0.01,
        });
        let config = rotary(2);
        m.configure(&config).expect("configure");
        m.write(&[10.0, 200.0], 0).expect("write");
        let mut counts = [0u32; 2];
        m.read(&mut counts, 10_000_000).expect("read");
        let target = 0.1;
        let expected = target * (1.0 - (-1.0f64).exp());
        assert!((m.position()[0] - expected).abs() < 1e-12);
        let spec = config.axis[0].encoder_spec();
        assert_eq!(counts[0], spec.raw_of(spec.counts_at(expected)));
        // Axis 1 is clamped to the limit of 100.
        assert!((m.position()[1] - 1.0 * (1.0 - (-1.0f64).exp())).abs() < 1e-12);
    }
}
