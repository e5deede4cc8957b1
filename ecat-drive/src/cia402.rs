//! The CiA 402 (IEC 61800-7-201) power drive system state machine, as the MainDevice
//! drives it: the state read from the statusword (0x6041), and the controlword (0x6040)
//! that takes the drive one transition closer to what the lifecycle asks for. Pure: no
//! bus, no clock; the caller counts the cycles a transition takes.

/// The drive's power state, decoded from the statusword (CiA 402 table 30).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    NotReadyToSwitchOn,
    SwitchOnDisabled,
    ReadyToSwitchOn,
    SwitchedOn,
    OperationEnabled,
    QuickStopActive,
    FaultReactionActive,
    Fault,
}

/// Statusword bits.
pub mod sw {
    pub const READY_TO_SWITCH_ON: u16 = 1 << 0;
    pub const SWITCHED_ON: u16 = 1 << 1;
    pub const OPERATION_ENABLED: u16 = 1 << 2;
    pub const FAULT: u16 = 1 << 3;
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    pub const QUICK_STOP: u16 = 1 << 5;
    pub const SWITCH_ON_DISABLED: u16 = 1 << 6;
    pub const WARNING: u16 = 1 << 7;
    pub const REMOTE: u16 = 1 << 9;
    pub const TARGET_REACHED: u16 = 1 << 10;
    pub const INTERNAL_LIMIT: u16 = 1 << 11;
}

/// Controlword commands (CiA 402 table 28; bits 0-3 and 7).
pub mod cw {
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    pub const QUICK_STOP: u16 = 0x0002;
    pub const SHUTDOWN: u16 = 0x0006;
    pub const SWITCH_ON: u16 = 0x0007;
    pub const DISABLE_OPERATION: u16 = 0x0007;
    pub const ENABLE_OPERATION: u16 = 0x000F;
    /// Acts on its rising edge: sent after a word without it.
    pub const FAULT_RESET: u16 = 0x0080;
}

impl State {
    /// The state a statusword reports (bits 0-3, 5, 6; the others are ignored).
    pub const fn of(statusword: u16) -> Self {
        match (statusword & 0x4F, statusword & 0x6F) {
            (0x08, _) => Self::Fault,
            (0x0F, _) => Self::FaultReactionActive,
            (0x40, _) => Self::SwitchOnDisabled,
            (_, 0x21) => Self::ReadyToSwitchOn,
            (_, 0x23) => Self::SwitchedOn,
            (_, 0x27) => Self::OperationEnabled,
            (_, 0x07) => Self::QuickStopActive,
            _ => Self::NotReadyToSwitchOn,
        }
    }

    pub const fn name(self) -> &'static str {
        match self {
            Self::NotReadyToSwitchOn => "not ready to switch on",
            Self::SwitchOnDisabled => "switch on disabled",
            Self::ReadyToSwitchOn => "ready to switch on",
            Self::SwitchedOn => "switched on",
            Self::OperationEnabled => "operation enabled",
            Self::QuickStopActive => "quick stop active",
            Self::FaultReactionActive => "fault reaction active",
            Self::Fault => "fault",
        }
    }
}

/// What the lifecycle wants of the drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Want {
    /// Operation enabled: torque follows the target (the session's `activate`), through
    /// a fault reset if the drive is in fault.
    Enabled,
    /// Switched on, no torque (`deactivate`): ready to be enabled again at once. A
    /// drive fault latches.
    Disabled,
    /// Switched on as `Disabled`, through a fault reset if the drive is in fault: the
    /// handshake's `configure`, since a new session is the operator's reset.
    Reset,
    /// The safe output: power stage off (`safe_stop`, shutdown). Disable voltage is
    /// accepted from every state but fault reaction, and the drive coasts.
    Off,
}

/// Where the drive stands against what is wanted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress {
    /// There.
    Done,
    /// One transition sent; read the statusword again next cycle.
    Going,
    /// The drive is in fault and `Enabled` was not asked (only `Enabled` resets).
    Faulted,
}

/// The master's side of the state machine: remembers the last controlword, so that a
/// fault reset is sent as an edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Master {
    last: u16,
}

impl Master {
    pub const fn new() -> Self {
        Self { last: 0 }
    }

    /// The controlword to send this cycle, given the statusword just read, and whether
    /// the drive is where `want` says.
    pub fn step(&mut self, statusword: u16, want: Want) -> (u16, Progress) {
        use State as S;
        let state = State::of(statusword);
        let (word, progress) = match (want, state) {
            (Want::Off, S::SwitchOnDisabled | S::NotReadyToSwitchOn) => {
                (cw::DISABLE_VOLTAGE, Progress::Done)
            }
            (Want::Off, S::Fault) => (cw::DISABLE_VOLTAGE, Progress::Done),
            (Want::Off, _) => (cw::DISABLE_VOLTAGE, Progress::Going),
            (_, S::FaultReactionActive) => (cw::DISABLE_VOLTAGE, Progress::Going),
            (Want::Disabled, S::Fault) => (cw::DISABLE_VOLTAGE, Progress::Faulted),
            (Want::Enabled | Want::Reset, S::Fault) => {
                // The reset acts on its rising edge: a word without it first.
                if self.last & cw::FAULT_RESET != 0 {
                    (cw::DISABLE_VOLTAGE, Progress::Going)
                } else {
                    (cw::FAULT_RESET, Progress::Going)
                }
            }
            // From quick stop active only disable voltage (12) and enable operation (16)
            // are transitions; the way back goes through switch on disabled.
            (_, S::NotReadyToSwitchOn | S::QuickStopActive) => {
                (cw::DISABLE_VOLTAGE, Progress::Going)
            }
            (_, S::SwitchOnDisabled) => (cw::SHUTDOWN, Progress::Going),
            (_, S::ReadyToSwitchOn) => (cw::SWITCH_ON, Progress::Going),
            (Want::Disabled | Want::Reset, S::SwitchedOn) => (cw::SWITCH_ON, Progress::Done),
            (Want::Enabled, S::SwitchedOn) => (cw::ENABLE_OPERATION, Progress::Going),
            (Want::Enabled, S::OperationEnabled) => (cw::ENABLE_OPERATION, Progress::Done),
            (Want::Disabled | Want::Reset, S::OperationEnabled) => {
                (cw::DISABLE_OPERATION, Progress::Going)
            }
        };
        self.last = word;
        (word, progress)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A drive that follows the controlword as CiA 402 says (the transitions a master
    /// may ask for), faulting when told to.
    struct Drive {
        state: State,
        last_cw: u16,
    }

    impl Drive {
        fn statusword(&self) -> u16 {
            match self.state {
                State::NotReadyToSwitchOn => 0x0000,
                State::SwitchOnDisabled => 0x0040,
                State::ReadyToSwitchOn => 0x0021,
                State::SwitchedOn => 0x0023,
                State::OperationEnabled => 0x0027 | sw::VOLTAGE_ENABLED,
                State::QuickStopActive => 0x0007,
                State::FaultReactionActive => 0x000F,
                State::Fault => 0x0008,
            }
        }

        fn take(&mut self, word: u16) {
            use State as S;
            let edge = word & cw::FAULT_RESET != 0 && self.last_cw & cw::FAULT_RESET == 0;
            self.last_cw = word;
            self.state = match (self.state, word & 0x8F) {
                (S::Fault, _) if edge => S::SwitchOnDisabled,
                (S::Fault | S::FaultReactionActive, _) => self.state,
                (_, w) if w & 0x02 == 0 => S::SwitchOnDisabled,
                (S::OperationEnabled, 0x02 | 0x03) => S::QuickStopActive,
                (S::QuickStopActive, 0x02 | 0x03) => S::QuickStopActive,
                (_, w) if w & 0x04 == 0 => {
                    if self.state == S::NotReadyToSwitchOn {
                        S::NotReadyToSwitchOn
                    } else {
                        S::SwitchOnDisabled
                    }
                }
                (S::SwitchOnDisabled | S::SwitchedOn | S::OperationEnabled, 0x06) => {
                    S::ReadyToSwitchOn
                }
                (S::ReadyToSwitchOn | S::OperationEnabled, 0x07) => S::SwitchedOn,
                (S::ReadyToSwitchOn | S::SwitchedOn | S::QuickStopActive, 0x0F) => {
                    S::OperationEnabled
                }
                (s, _) => s,
            };
        }
    }

    /// Steps until done or `limit` cycles; the cycles taken and the words sent.
    fn drive_to(d: &mut Drive, m: &mut Master, want: Want, limit: usize) -> (usize, Vec<u16>) {
        let mut words = Vec::new();
        for k in 0..limit {
            let (w, p) = m.step(d.statusword(), want);
            words.push(w);
            d.take(w);
            if p == Progress::Done {
                return (k, words);
            }
        }
        panic!(
            "not {want:?} in {limit} cycles: {:?}, sent {words:x?}",
            d.state
        );
    }

    #[test]
    fn a_new_session_resets_a_drive_fault_and_a_disable_leaves_it_latched() {
        let faulted = || Drive {
            state: State::Fault,
            last_cw: 0,
        };
        // Disabled (after a session, idling): the fault stays, the master says so.
        let (mut d, mut m) = (faulted(), Master::new());
        let (w, p) = m.step(d.statusword(), Want::Disabled);
        d.take(w);
        assert_eq!((p, d.state), (Progress::Faulted, State::Fault));
        // Reset (the handshake's configure): fault reset on its edge, then switched on.
        let (mut d, mut m) = (faulted(), Master::new());
        let (_, words) = drive_to(&mut d, &mut m, Want::Reset, 10);
        assert_eq!(words[0], cw::FAULT_RESET, "{words:x?}");
        assert_eq!(d.state, State::SwitchedOn);
        // From operation enabled, Reset disables as Disabled does.
        let mut d = Drive {
            state: State::OperationEnabled,
            last_cw: 0,
        };
        let (_, words) = drive_to(&mut d, &mut Master::new(), Want::Reset, 10);
        assert_eq!(words[0], cw::DISABLE_OPERATION);
        assert_eq!(d.state, State::SwitchedOn);
    }

    #[test]
    fn statuswords_decode_to_their_states_whatever_the_other_bits() {
        for (word, state) in [
            (0x0000, State::NotReadyToSwitchOn),
            (0x0040, State::SwitchOnDisabled),
            (0x0021, State::ReadyToSwitchOn),
            (0x0023, State::SwitchedOn),
            (0x0027, State::OperationEnabled),
            (0x0007, State::QuickStopActive),
            (0x000F, State::FaultReactionActive),
            (0x0008, State::Fault),
            // KickCAT's ecat402 drive: READY 0x31, SWITCHED ON 0x33, ENABLED 0x37.
            (0x0031, State::ReadyToSwitchOn),
            (0x0033, State::SwitchedOn),
            (0x0037, State::OperationEnabled),
        ] {
            assert_eq!(State::of(word), state, "{word:#06x}");
            // Voltage, warning, remote, target reached, limit: not the state's bits.
            let noise = sw::VOLTAGE_ENABLED | sw::WARNING | sw::REMOTE | sw::TARGET_REACHED;
            assert_eq!(
                State::of(word | (noise & !0x6F)),
                state,
                "{word:#06x} with noise"
            );
        }
    }

    #[test]
    fn enabling_goes_shutdown_switch_on_enable_operation_and_disabling_back_to_switched_on() {
        let mut d = Drive {
            state: State::SwitchOnDisabled,
            last_cw: 0,
        };
        let mut m = Master::new();
        let (cycles, words) = drive_to(&mut d, &mut m, Want::Enabled, 10);
        assert_eq!(
            words,
            [
                cw::SHUTDOWN,
                cw::SWITCH_ON,
                cw::ENABLE_OPERATION,
                cw::ENABLE_OPERATION
            ]
        );
        assert_eq!(cycles, 3);
        assert_eq!(d.state, State::OperationEnabled);
        let (_, words) = drive_to(&mut d, &mut m, Want::Disabled, 10);
        assert_eq!(words, [cw::DISABLE_OPERATION, cw::SWITCH_ON]);
        assert_eq!(d.state, State::SwitchedOn);
        let (_, words) = drive_to(&mut d, &mut m, Want::Enabled, 10);
        assert_eq!(
            words,
            [cw::ENABLE_OPERATION, cw::ENABLE_OPERATION],
            "at once from switched on"
        );
    }

    #[test]
    fn a_fault_is_reset_on_an_edge_only_when_enabling_and_off_from_every_state() {
        let mut m = Master::new();
        let mut d = Drive {
            state: State::Fault,
            last_cw: cw::FAULT_RESET,
        };
        // Disabled does not reset a fault: it reports it.
        assert_eq!(
            m.step(d.statusword(), Want::Disabled),
            (cw::DISABLE_VOLTAGE, Progress::Faulted)
        );
        let (_, words) = drive_to(&mut d, &mut m, Want::Enabled, 10);
        assert_eq!(words[0], cw::FAULT_RESET, "{words:x?}");
        assert_eq!(d.state, State::OperationEnabled);
        // A new master on a drive whose last word already had the reset bit (no edge
        // the first time): it drops the bit and sends it again.
        let mut m = Master::new();
        let mut d = Drive {
            state: State::Fault,
            last_cw: cw::FAULT_RESET,
        };
        let mut sent = Vec::new();
        for _ in 0..3 {
            let (w, _) = m.step(d.statusword(), Want::Enabled);
            sent.push(w);
            d.take(w);
        }
        assert_eq!(
            sent,
            [cw::FAULT_RESET, cw::DISABLE_VOLTAGE, cw::FAULT_RESET]
        );
        assert_eq!(d.state, State::SwitchOnDisabled, "reset on the second edge");
        // Off is reached from every state in at most two cycles (fault reaction waits).
        for start in [
            State::NotReadyToSwitchOn,
            State::SwitchOnDisabled,
            State::ReadyToSwitchOn,
            State::SwitchedOn,
            State::OperationEnabled,
            State::QuickStopActive,
            State::Fault,
        ] {
            let mut d = Drive {
                state: start,
                last_cw: 0,
            };
            let (cycles, words) = drive_to(&mut d, &mut Master::new(), Want::Off, 3);
            assert!(cycles <= 1, "{start:?}: {words:x?}");
            assert!(words.iter().all(|w| *w == cw::DISABLE_VOLTAGE), "{start:?}");
        }
    }

    #[test]
    fn from_quick_stop_active_the_way_to_enabled_and_disabled_goes_through_disable_voltage() {
        for want in [Want::Enabled, Want::Disabled] {
            let mut d = Drive {
                state: State::QuickStopActive,
                last_cw: cw::QUICK_STOP,
            };
            let (_, words) = drive_to(&mut d, &mut Master::new(), want, 10);
            assert_eq!(words[..2], [cw::DISABLE_VOLTAGE, cw::SHUTDOWN], "{want:?}");
        }
    }

    #[test]
    fn a_drive_that_never_answers_keeps_the_master_going_never_done() {
        // The caller's cycle bound is what ends it: the master reports no progress.
        let mut m = Master::new();
        for _ in 0..100 {
            let (_, p) = m.step(0x0040, Want::Enabled);
            assert_eq!(p, Progress::Going);
        }
    }
}
