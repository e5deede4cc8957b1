//! The drive's side: what a device does with each command, whatever the transport.
//!
//! [`DriveDevice`] is what a plant simulator or a real drive-I/O adapter implements.
//! [`DeviceServer`] wraps it with the rules every backend must follow identically:
//! validate the command, answer handshakes without advancing, check that sequence
//! numbers increase, hold the safe output (zero) on anything invalid or disabled, and
//! stamp the feedback. A valid handshake (sync) command starts a new session: the
//! sequence starts again and the faults of the previous session are cleared, so that a
//! restarted controller can drive a drive that kept running. The in-process backend and the shared-memory device end both call
//! [`DeviceServer::answer`], so they cannot drift apart.

use crate::message::{
    CommandMode, DriveCommand, DriveFeedback, FAULT_BAD_COMMAND, FAULT_LIMITED, FAULT_SEQUENCE,
    FAULT_WATCHDOG, MAX_AXES, STATUS_ENABLED, STATUS_SAFE_OUTPUT,
};

/// A drive, real or simulated, as the HAL sees it.
pub trait DriveDevice {
    /// Number of axes (1..=MAX_AXES).
    fn axes(&self) -> usize;
    /// The command mode the drive accepts.
    fn mode(&self) -> CommandMode;
    /// Applies `output` (one value per axis; zero is the safe output) for `dt_s`
    /// seconds. Returns true if the drive clamped any value to its limits.
    fn advance(&mut self, output: &[f64], dt_s: f64) -> bool;
    /// Latches the raw encoder counters.
    fn sample(&mut self, counts: &mut [u32]);
}

/// How time passes for the device between two commands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Advance {
    /// Exactly one control period per command (lockstep).
    Period,
    /// The given wall-clock interval since the previous command (real time).
    Elapsed(f64),
}

/// Serves commands to a [`DriveDevice`] by the common rules.
#[derive(Debug)]
pub struct DeviceServer<D> {
    device: D,
    period_s: f64,
    period_ns: u64,
    time_ns: u64,
    last_seq: Option<u64>,
    fault: u32,
    served: u64,
    /// The output applied over the last period: a drive holds it until the next command.
    held: [f64; MAX_AXES],
    /// Longest the drive holds an output without a fresh command, s (None: forever).
    gap_watchdog_s: Option<f64>,
}

impl<D: DriveDevice> DeviceServer<D> {
    pub fn new(device: D, period_s: f64) -> Self {
        Self {
            device,
            period_s,
            period_ns: (period_s * 1e9).round() as u64,
            time_ns: 0,
            last_seq: None,
            fault: 0,
            served: 0,
            held: [0.0; MAX_AXES],
            gap_watchdog_s: None,
        }
    }

    pub fn device(&self) -> &D {
        &self.device
    }

    pub fn device_mut(&mut self) -> &mut D {
        &mut self.device
    }

    /// Makes the drive hold an output for at most `watchdog_s` when a command comes
    /// late ([`Advance::Elapsed`] longer than a period): past that it goes to its safe
    /// output (zero), reports [`FAULT_WATCHDOG`] and stays safe until the next session,
    /// as a drive's watchdog does. For a device served from commands' stamps (the
    /// in-process backend); a transport with a wall-clock watchdog of its own calls
    /// [`DeviceServer::watchdog_expired`] instead.
    pub fn set_gap_watchdog(&mut self, watchdog_s: Option<f64>) {
        self.gap_watchdog_s = watchdog_s;
    }

    /// The control period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Commands answered so far (handshakes included).
    pub fn served(&self) -> u64 {
        self.served
    }

    /// Answers one command. Never fails: a bad command is answered with the safe output
    /// and a fault bit, so the controller learns of it in the same cycle.
    pub fn answer(&mut self, command: &DriveCommand, advance: Advance) -> DriveFeedback {
        let axes = self.device.axes();
        let mut status = 0;
        let valid = command.check(axes, self.device.mode()).is_ok();
        if valid && command.is_sync() {
            // A new session: a (re)started controller begins its own sequence.
            self.last_seq = None;
            self.fault = 0;
            self.held = [0.0; MAX_AXES];
        }
        let in_order = self.last_seq.is_none_or(|last| command.seq > last);
        if !valid {
            self.fault |= FAULT_BAD_COMMAND;
        }
        if valid && !in_order {
            self.fault |= FAULT_SEQUENCE;
        }
        if valid && in_order {
            self.last_seq = Some(command.seq);
        }
        if !command.is_sync() || !valid {
            let dt = match advance {
                Advance::Period => self.period_s,
                Advance::Elapsed(dt) => dt,
            };
            // A tripped watchdog holds the safe output until the next session.
            let mut apply =
                valid && in_order && command.is_enabled() && self.fault & FAULT_WATCHDOG == 0;
            let zero = [0.0; MAX_AXES];
            let output = if apply {
                &command.value[..axes]
            } else {
                &zero[..axes]
            };
            // A command that comes more than a period after the previous one (the
            // controller overran and skipped periods) finds the drive still holding the
            // previous output; the new one acts from now, for one period.
            let gap = dt - self.period_s;
            let limited = if dt > 1.5 * self.period_s {
                let held = self.held;
                match self.gap_watchdog_s {
                    Some(w) if gap > w && held[..axes].iter().any(|v| *v != 0.0) => {
                        // Held for the watchdog time, then safe for the rest of the gap
                        // and for this period: the late command is not applied.
                        self.fault |= FAULT_WATCHDOG;
                        apply = false;
                        let limited = self.device.advance(&held[..axes], w);
                        self.device.advance(&zero[..axes], gap - w + self.period_s);
                        limited
                    }
                    _ => {
                        self.device.advance(&held[..axes], gap)
                            | self.device.advance(output, self.period_s)
                    }
                }
            } else {
                self.device.advance(output, dt)
            };
            if limited {
                self.fault |= FAULT_LIMITED;
            }
            self.held = [0.0; MAX_AXES];
            if apply {
                self.held[..axes].copy_from_slice(output);
            }
            self.time_ns += match advance {
                Advance::Period => self.period_ns,
                Advance::Elapsed(dt) => (dt * 1e9).round() as u64,
            };
            status |= if apply {
                STATUS_ENABLED
            } else {
                STATUS_SAFE_OUTPUT
            };
        } else {
            status |= STATUS_SAFE_OUTPUT;
        }
        let mut feedback = DriveFeedback::zeroed(axes);
        feedback.answers_seq = command.seq;
        feedback.stamp_ns = self.time_ns;
        feedback.status = status;
        feedback.fault = self.fault;
        self.device.sample(&mut feedback.counts[..axes]);
        self.served += 1;
        feedback
    }

    /// The watchdog expired: no fresh command came within the drive's watchdog time.
    /// The drive holds its safe output (zero), whatever later commands say, and
    /// reports [`FAULT_WATCHDOG`] until the next session (a handshake). `elapsed_s` is the real time that passed without a command, for
    /// which the device is advanced under the safe output; `None` in lockstep, where
    /// time passes only with commands.
    pub fn watchdog_expired(&mut self, elapsed_s: Option<f64>) {
        self.fault |= FAULT_WATCHDOG;
        self.held = [0.0; MAX_AXES];
        if let Some(dt) = elapsed_s {
            let zero = [0.0; MAX_AXES];
            let axes = self.device.axes();
            self.device.advance(&zero[..axes], dt);
            self.time_ns += (dt * 1e9).round() as u64;
        }
    }

    /// Fault bits the next feedback will carry.
    pub fn fault(&self) -> u32 {
        self.fault
    }

    /// Clears the sticky fault bits (after the controller has seen them).
    pub fn clear_faults(&mut self) {
        self.fault = 0;
    }

    /// Forgets the sequence so that a restarted controller can begin again at 0.
    pub fn reset_sequence(&mut self) {
        self.last_seq = None;
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::message::FLAG_ENABLE;

    /// Position integrates the output; counts are the position in thousandths. The test
    /// device of this crate's unit tests (the ipc tests use it too).
    #[derive(Debug, Default)]
    pub(crate) struct Integrator(pub(crate) f64);

    impl DriveDevice for Integrator {
        fn axes(&self) -> usize {
            1
        }
        fn mode(&self) -> CommandMode {
            CommandMode::Torque
        }
        fn advance(&mut self, output: &[f64], dt_s: f64) -> bool {
            self.0 += output[0] * dt_s;
            false
        }
        fn sample(&mut self, counts: &mut [u32]) {
            counts[0] = (self.0 * 1000.0).round() as i64 as u32;
        }
    }

    fn enabled(seq: u64, u: f64) -> DriveCommand {
        let mut c = DriveCommand::zeroed(seq, 0, CommandMode::Torque, 1);
        c.flags = FLAG_ENABLE;
        c.value[0] = u;
        c
    }

    #[test]
    fn a_tripped_watchdog_holds_the_safe_output_until_the_next_session() {
        let mut s = DeviceServer::new(Integrator::default(), 0.001);
        s.answer(
            &DriveCommand::sync(0, CommandMode::Torque, 1),
            Advance::Period,
        );
        let before = s.answer(&enabled(1, 1000.0), Advance::Period);
        assert_eq!(before.counts[0], 1000);
        // Real time passes without a command: the world moves on under zero output.
        s.watchdog_expired(Some(0.5));
        assert_eq!(s.device().0, 1.0, "zero output for the elapsed time");
        let late = s.answer(&enabled(2, 1000.0), Advance::Period);
        assert_ne!(late.fault & FAULT_WATCHDOG, 0);
        assert_eq!(late.status, STATUS_SAFE_OUTPUT);
        assert_eq!(late.counts[0], 1000, "a late command is not applied");
        assert_eq!(late.stamp_ns, 1_000_000 + 500_000_000 + 1_000_000);
        let fb = s.answer(
            &DriveCommand::sync(0, CommandMode::Torque, 1),
            Advance::Period,
        );
        assert_eq!(fb.fault, 0, "a new session clears the watchdog");
        let fb = s.answer(&enabled(1, 1000.0), Advance::Period);
        assert_eq!(fb.status, STATUS_ENABLED);
        assert_eq!(fb.counts[0], 2000);
    }

    #[test]
    fn in_lockstep_a_tripped_watchdog_does_not_move_time() {
        let mut s = DeviceServer::new(Integrator::default(), 0.001);
        s.answer(
            &DriveCommand::sync(0, CommandMode::Torque, 1),
            Advance::Period,
        );
        s.answer(&enabled(1, 1.0), Advance::Period);
        s.watchdog_expired(None);
        assert_ne!(s.fault() & FAULT_WATCHDOG, 0);
        let fb = s.answer(
            &DriveCommand::zeroed(2, 0, CommandMode::Torque, 1),
            Advance::Period,
        );
        assert_eq!(fb.stamp_ns, 2_000_000, "only the commands' periods");
    }

    /// Records (output, dt) of every advance.
    #[derive(Debug, Default)]
    struct Log(Vec<(f64, f64)>);

    impl DriveDevice for Log {
        fn axes(&self) -> usize {
            1
        }
        fn mode(&self) -> CommandMode {
            CommandMode::Torque
        }
        fn advance(&mut self, output: &[f64], dt_s: f64) -> bool {
            self.0.push((output[0], dt_s));
            false
        }
        fn sample(&mut self, _: &mut [u32]) {}
    }

    /// An enabled command of one axis.
    fn enabled_at(seq: u64, v: f64) -> DriveCommand {
        let mut c = DriveCommand::zeroed(seq, 0, CommandMode::Torque, 1);
        c.flags = FLAG_ENABLE;
        c.value[0] = v;
        c
    }

    #[test]
    fn after_a_gap_the_previous_output_is_held_and_the_new_one_acts_for_one_period() {
        let mut server = DeviceServer::new(Log::default(), 0.001);
        server.answer(
            &DriveCommand::sync(0, CommandMode::Torque, 1),
            Advance::Period,
        );
        server.answer(&enabled_at(1, 2.0), Advance::Period);
        server.answer(&enabled_at(2, 5.0), Advance::Elapsed(0.004));
        server.answer(&enabled_at(3, 7.0), Advance::Elapsed(0.001));
        let log = &server.device().0;
        assert_eq!(log.len(), 4);
        assert_eq!(log[0], (2.0, 0.001));
        assert_eq!(log[1].0, 2.0, "the previous output is held through the gap");
        assert!((log[1].1 - 0.003).abs() < 1e-12);
        assert_eq!(log[2], (5.0, 0.001));
        assert_eq!(log[3], (7.0, 0.001));
    }

    #[test]
    fn a_gap_longer_than_the_watchdog_ends_in_the_safe_output_and_a_fault() {
        let mut server = DeviceServer::new(Log::default(), 0.001);
        server.set_gap_watchdog(Some(0.050));
        server.answer(
            &DriveCommand::sync(0, CommandMode::Torque, 1),
            Advance::Period,
        );
        server.answer(&enabled_at(1, 2.0), Advance::Period);
        // 30 ms late: inside the watchdog, held and then applied.
        let fb = server.answer(&enabled_at(2, 3.0), Advance::Elapsed(0.031));
        assert_eq!(fb.fault & FAULT_WATCHDOG, 0);
        // 200 ms late: held 50 ms, then safe; the late command is refused.
        let fb = server.answer(&enabled_at(3, 4.0), Advance::Elapsed(0.201));
        assert_ne!(fb.fault & FAULT_WATCHDOG, 0);
        assert_eq!(fb.status, STATUS_SAFE_OUTPUT);
        let log = &server.device().0;
        assert_eq!(
            log[3].0, 3.0,
            "the last output is held for the watchdog time"
        );
        assert!((log[3].1 - 0.050).abs() < 1e-12);
        assert_eq!(
            log[4].0, 0.0,
            "then the safe output, for the rest of the gap and this period"
        );
        assert!((log[4].1 - 0.151).abs() < 1e-12);
        // Safe until the next session.
        let fb = server.answer(&enabled_at(4, 5.0), Advance::Period);
        assert_eq!(fb.status, STATUS_SAFE_OUTPUT);
        assert_eq!(server.device().0.last(), Some(&(0.0, 0.001)));
    }
}
