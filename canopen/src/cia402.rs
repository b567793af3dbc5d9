//! The CiA 402 drive profile's power state machine (CiA 402-2 §8.1): the
//! state is read from the statusword (0x6041) with the masks of the
//! profile, never assumed from the controlword (0x6040) written; the
//! controlword commands move it. Enabling walks the states one transition
//! at a time and waits for each to be read back; a fault is left for an
//! explicit operator reset.

/// Object index of the controlword.
pub const CONTROLWORD: u16 = 0x6040;
/// Object index of the statusword.
pub const STATUSWORD: u16 = 0x6041;
/// Object index of the modes of operation.
pub const MODES_OF_OPERATION: u16 = 0x6060;
/// Object index of the modes of operation display.
pub const MODES_OF_OPERATION_DISPLAY: u16 = 0x6061;
/// Object index of the error code (CiA 402: the last fault's, by its
/// CiA 301 emergency error code).
pub const ERROR_CODE: u16 = 0x603F;

/// A state of the power state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum State {
    /// Not ready to switch on (mask 0x4F, value 0x00).
    NotReadyToSwitchOn,
    /// Switch on disabled (0x4F, 0x40).
    SwitchOnDisabled,
    /// Ready to switch on (0x6F, 0x21).
    ReadyToSwitchOn,
    /// Switched on (0x6F, 0x23).
    SwitchedOn,
    /// Operation enabled (0x6F, 0x27).
    OperationEnabled,
    /// Quick stop active (0x6F, 0x07).
    QuickStopActive,
    /// Fault reaction active (0x4F, 0x0F).
    FaultReactionActive,
    /// Fault (0x4F, 0x08).
    Fault,
}

impl State {
    /// The state a statusword shows, if it shows one of the profile's.
    pub fn from_statusword(sw: u16) -> Option<State> {
        Some(match (sw & 0x4F, sw & 0x6F) {
            (0x00, _) => State::NotReadyToSwitchOn,
            (0x40, _) => State::SwitchOnDisabled,
            (0x0F, _) => State::FaultReactionActive,
            (0x08, _) => State::Fault,
            (_, 0x21) => State::ReadyToSwitchOn,
            (_, 0x23) => State::SwitchedOn,
            (_, 0x27) => State::OperationEnabled,
            (_, 0x07) => State::QuickStopActive,
            _ => return None,
        })
    }

    /// The state's name as CiA 402 gives it.
    pub fn name(self) -> &'static str {
        match self {
            State::NotReadyToSwitchOn => "Not ready to switch on",
            State::SwitchOnDisabled => "Switch on disabled",
            State::ReadyToSwitchOn => "Ready to switch on",
            State::SwitchedOn => "Switched on",
            State::OperationEnabled => "Operation enabled",
            State::QuickStopActive => "Quick stop active",
            State::FaultReactionActive => "Fault reaction active",
            State::Fault => "Fault",
        }
    }

    /// The statusword a drive in this state shows (voltage enabled where
    /// the power is on; bits the masks leave free at zero).
    pub fn statusword(self) -> u16 {
        match self {
            State::NotReadyToSwitchOn => 0x0000,
            State::SwitchOnDisabled => 0x0040,
            State::ReadyToSwitchOn => 0x0031,
            State::SwitchedOn => 0x0033,
            State::OperationEnabled => 0x0037,
            State::QuickStopActive => 0x0017,
            State::FaultReactionActive => 0x001F,
            State::Fault => 0x0008,
        }
    }
}

/// Statusword bit 3: fault.
pub const SW_FAULT: u16 = 1 << 3;
/// Statusword bit 4: voltage enabled.
pub const SW_VOLTAGE_ENABLED: u16 = 1 << 4;
/// Statusword bit 7: warning.
pub const SW_WARNING: u16 = 1 << 7;
/// Statusword bit 9: remote (the controlword is obeyed).
pub const SW_REMOTE: u16 = 1 << 9;
/// Statusword bit 10: target reached.
pub const SW_TARGET_REACHED: u16 = 1 << 10;
/// Statusword bit 11: internal limit active.
pub const SW_INTERNAL_LIMIT: u16 = 1 << 11;
/// Statusword bit 12 in the cyclic synchronous modes: the drive follows
/// the command value.
pub const SW_FOLLOWING: u16 = 1 << 12;

/// A controlword command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Command {
    /// 0x0006: to Ready to switch on.
    Shutdown,
    /// 0x0007: to Switched on.
    SwitchOn,
    /// 0x000F: to Operation enabled.
    EnableOperation,
    /// 0x0007 from Operation enabled: back to Switched on.
    DisableOperation,
    /// 0x0000: to Switch on disabled.
    DisableVoltage,
    /// 0x0002: to Quick stop active.
    QuickStop,
    /// 0x0080: fault reset (on its rising edge; send a controlword without
    /// bit 7 before it).
    FaultReset,
}

impl Command {
    /// The controlword.
    pub fn word(self) -> u16 {
        match self {
            Command::Shutdown => 0x0006,
            Command::SwitchOn | Command::DisableOperation => 0x0007,
            Command::EnableOperation => 0x000F,
            Command::DisableVoltage => 0x0000,
            Command::QuickStop => 0x0002,
            Command::FaultReset => 0x0080,
        }
    }

    /// The command a controlword gives, as a drive reads it (CiA 402-2
    /// Table 25; bit 7 a fault reset on its rising edge, judged by the
    /// caller).
    pub fn from_word(cw: u16) -> Option<Command> {
        if cw & 0x0080 != 0 {
            return Some(Command::FaultReset);
        }
        Some(match cw & 0x000F {
            w if w & 0x02 == 0 => Command::DisableVoltage,
            w if w & 0x04 == 0 => Command::QuickStop,
            0x06 | 0x0E => Command::Shutdown,
            0x07 => Command::SwitchOn,
            0x0F => Command::EnableOperation,
            _ => return None,
        })
    }
}

/// What to do to reach Operation enabled from the state read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Enable {
    /// Send this command, then read the statusword again.
    Send(Command),
    /// Wait: the drive moves on by itself (Not ready to switch on, Fault
    /// reaction active).
    Wait,
    /// Operation enabled is reached.
    Done,
    /// The drive is in Fault: a reset is an operator's explicit action.
    Faulted,
}

/// The next step towards Operation enabled from `state`.
pub fn enable_step(state: State) -> Enable {
    match state {
        State::NotReadyToSwitchOn | State::FaultReactionActive => Enable::Wait,
        State::SwitchOnDisabled => Enable::Send(Command::Shutdown),
        State::ReadyToSwitchOn => Enable::Send(Command::SwitchOn),
        State::SwitchedOn => Enable::Send(Command::EnableOperation),
        State::OperationEnabled => Enable::Done,
        // Back through Switch on disabled: leaving a quick stop straight
        // for Operation enabled depends on the drive's option code.
        State::QuickStopActive => Enable::Send(Command::DisableVoltage),
        State::Fault => Enable::Faulted,
    }
}

/// The state a drive moves to when it obeys `cmd` in `state` (CiA 402-2
/// Figure 8): what a simulated drive does, and what a master expects to
/// read back. A command a state does not take leaves it where it is.
pub fn transition(state: State, cmd: Command) -> State {
    use Command as C;
    use State as S;
    match (state, cmd) {
        (S::SwitchOnDisabled, C::Shutdown) => S::ReadyToSwitchOn,
        (S::ReadyToSwitchOn, C::SwitchOn) => S::SwitchedOn,
        (S::ReadyToSwitchOn, C::EnableOperation) => S::SwitchedOn,
        (S::SwitchedOn, C::EnableOperation) => S::OperationEnabled,
        (S::OperationEnabled, C::DisableOperation) => S::SwitchedOn,
        (S::SwitchedOn | S::OperationEnabled, C::Shutdown) => S::ReadyToSwitchOn,
        (S::OperationEnabled, C::QuickStop) => S::QuickStopActive,
        (S::ReadyToSwitchOn | S::SwitchedOn, C::QuickStop) => S::SwitchOnDisabled,
        (
            S::ReadyToSwitchOn | S::SwitchedOn | S::OperationEnabled | S::QuickStopActive,
            C::DisableVoltage,
        ) => S::SwitchOnDisabled,
        (S::Fault, C::FaultReset) => S::SwitchOnDisabled,
        (s, _) => s,
    }
}

/// Object index of the abort connection option code.
pub const ABORT_CONNECTION: u16 = 0x6007;

/// Object index of the quick stop option code.
pub const QUICK_STOP_OPTION: u16 = 0x605A;

/// Object index of the shutdown option code (INTEGER16): what the Shutdown
/// command does from Operation enabled (transition 8) — 0 disables the
/// drive function at once, 1 slows down on the slow-down ramp first.
pub const SHUTDOWN_OPTION: u16 = 0x605B;

/// Object index of the fault reaction option code (INTEGER16): what a
/// drive does when it faults, before it is in Fault with its power stage
/// off — 0 disables the drive function at once (the motor free), 1 slows
/// down on the slow-down ramp, 2 on the quick stop ramp, 3 on the current
/// limit, 4 on the voltage limit.
pub const FAULT_REACTION_OPTION: u16 = 0x605E;

/// The shutdown option code Thera writes to every drive (0x605B = 0): a
/// session shuts a drive down only once its device is at rest (and
/// lowered, where it must be), so the drive function is disabled at once
/// and the declared hold takes the load.
pub const SHUTDOWN_AT_ONCE: i16 = 0;

/// The fault reaction option code Thera writes to every drive (0x605E =
/// 2): a drive that faults while its axis moves slows it down on its quick
/// stop ramp before its power stage goes off, rather than letting it run
/// free into its hold.
pub const FAULT_QUICK_STOP_RAMP: i16 = 2;

/// The quick stop option code (0x605A, INTEGER16): what a drive does on the
/// Quick stop command (the controlword's, or 0x6007's on a lost master).
/// Codes 1 to 4 slow down (on the slow-down ramp, the quick stop ramp, the
/// current limit, the voltage limit) and then go to Switch on disabled, the
/// power stage off; 5 to 8 slow down the same ways and stay in Quick stop
/// active, holding; 0 disables the drive function at once. The profile's
/// default is 2: a drive whose 0x605A was never written releases its axis
/// after a quick stop. Negative codes are manufacturer-specific.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum QuickStopOption {
    /// 2: the quick stop ramp, then Switch on disabled (power stage off).
    RampThenRelease,
    /// 6: the quick stop ramp, then stay in Quick stop active (holding).
    RampThenHold,
}

impl QuickStopOption {
    /// The value written to 0x605A.
    pub fn code(self) -> i16 {
        match self {
            QuickStopOption::RampThenRelease => 2,
            QuickStopOption::RampThenHold => 6,
        }
    }

    /// Whether a drive with 0x605A = `code` stays in Quick stop active
    /// once stopped (5 to 8), rather than going on to Switch on disabled.
    pub fn stays(code: i16) -> bool {
        (5..=8).contains(&code)
    }

    /// Its meaning in the profile.
    pub fn name(self) -> &'static str {
        match self {
            QuickStopOption::RampThenRelease => {
                "slow down on the quick stop ramp, then Switch on disabled"
            }
            QuickStopOption::RampThenHold => {
                "slow down on the quick stop ramp and stay in Quick stop active"
            }
        }
    }
}

/// The abort connection option code (0x6007, INTEGER16): what a drive does
/// on its own when its connection to the master is lost — a heartbeat
/// event of its heartbeat consumer (0x1016), among others. Negative codes
/// are manufacturer-specific and not used here.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AbortOption {
    /// 0: no action.
    NoAction,
    /// 1: fault signal (to Fault).
    Fault,
    /// 2: the Disable voltage command (to Switch on disabled: power stage
    /// off).
    DisableVoltage,
    /// 3: the Quick stop command (Operation enabled to Quick stop active).
    QuickStop,
}

impl AbortOption {
    /// The value written to 0x6007.
    pub fn code(self) -> i16 {
        match self {
            AbortOption::NoAction => 0,
            AbortOption::Fault => 1,
            AbortOption::DisableVoltage => 2,
            AbortOption::QuickStop => 3,
        }
    }

    /// The option of a 0x6007 value (none for a manufacturer's own).
    pub fn from_code(code: i16) -> Option<AbortOption> {
        Some(match code {
            0 => AbortOption::NoAction,
            1 => AbortOption::Fault,
            2 => AbortOption::DisableVoltage,
            3 => AbortOption::QuickStop,
            _ => return None,
        })
    }

    /// Its name in the profile.
    pub fn name(self) -> &'static str {
        match self {
            AbortOption::NoAction => "no action",
            AbortOption::Fault => "fault signal",
            AbortOption::DisableVoltage => "Disable voltage",
            AbortOption::QuickStop => "Quick stop",
        }
    }
}

/// Modes of operation (0x6060 / 0x6061).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Mode {
    /// 1: profile position.
    ProfilePosition,
    /// 3: profile velocity.
    ProfileVelocity,
    /// 4: profile torque.
    ProfileTorque,
    /// 6: homing.
    Homing,
    /// 8: cyclic synchronous position.
    CyclicPosition,
    /// 9: cyclic synchronous velocity.
    CyclicVelocity,
    /// 10: cyclic synchronous torque.
    CyclicTorque,
}

impl Mode {
    /// The value written to 0x6060.
    pub fn code(self) -> i8 {
        match self {
            Mode::ProfilePosition => 1,
            Mode::ProfileVelocity => 3,
            Mode::ProfileTorque => 4,
            Mode::Homing => 6,
            Mode::CyclicPosition => 8,
            Mode::CyclicVelocity => 9,
            Mode::CyclicTorque => 10,
        }
    }

    /// The mode of a 0x6061 value.
    pub fn from_code(code: i8) -> Option<Mode> {
        Some(match code {
            1 => Mode::ProfilePosition,
            3 => Mode::ProfileVelocity,
            4 => Mode::ProfileTorque,
            6 => Mode::Homing,
            8 => Mode::CyclicPosition,
            9 => Mode::CyclicVelocity,
            10 => Mode::CyclicTorque,
            _ => return None,
        })
    }

    /// Its bit in the supported drive modes (0x6502).
    pub fn supported_bit(self) -> u32 {
        1 << match self {
            Mode::ProfilePosition => 0,
            Mode::ProfileVelocity => 2,
            Mode::ProfileTorque => 3,
            Mode::Homing => 5,
            Mode::CyclicPosition => 7,
            Mode::CyclicVelocity => 8,
            Mode::CyclicTorque => 9,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: [State; 8] = [
        State::NotReadyToSwitchOn,
        State::SwitchOnDisabled,
        State::ReadyToSwitchOn,
        State::SwitchedOn,
        State::OperationEnabled,
        State::QuickStopActive,
        State::FaultReactionActive,
        State::Fault,
    ];

    #[test]
    fn statuswords_decode_with_the_profiles_masks() {
        for (sw, state) in [
            (0x0000, State::NotReadyToSwitchOn),
            (0x0250, State::SwitchOnDisabled),
            (0x0231, State::ReadyToSwitchOn),
            (0x0233, State::SwitchedOn),
            (0x1637, State::OperationEnabled),
            (0x0217, State::QuickStopActive),
            (0x021F, State::FaultReactionActive),
            (0x0208, State::Fault),
            (0x0288, State::Fault),
        ] {
            assert_eq!(State::from_statusword(sw), Some(state), "{sw:#06x}");
        }
        for s in ALL {
            assert_eq!(
                State::from_statusword(s.statusword()),
                Some(s),
                "{}",
                s.name()
            );
        }
        // Bits the masks do not fix are no state of their own.
        assert_eq!(State::from_statusword(0x0001), None);
    }

    #[test]
    fn enabling_walks_the_transitions_and_stops_at_a_fault() {
        let mut s = State::SwitchOnDisabled;
        let mut words = Vec::new();
        loop {
            match enable_step(s) {
                Enable::Send(c) => {
                    words.push(c.word());
                    s = transition(s, Command::from_word(c.word()).unwrap());
                }
                Enable::Done => break,
                other => panic!("{other:?} in {}", s.name()),
            }
        }
        assert_eq!(words, [0x0006, 0x0007, 0x000F]);
        assert_eq!(enable_step(State::Fault), Enable::Faulted);
        assert_eq!(
            enable_step(State::QuickStopActive),
            Enable::Send(Command::DisableVoltage)
        );
        assert_eq!(
            transition(State::Fault, Command::EnableOperation),
            State::Fault
        );
        assert_eq!(
            transition(State::Fault, Command::FaultReset),
            State::SwitchOnDisabled
        );
        assert_eq!(
            transition(State::OperationEnabled, Command::QuickStop),
            State::QuickStopActive
        );
        assert_eq!(Command::from_word(0x0002), Some(Command::QuickStop));
        assert_eq!(Command::from_word(0x0000), Some(Command::DisableVoltage));
        assert_eq!(Command::from_word(0x0086), Some(Command::FaultReset));
    }

    #[test]
    fn modes_of_operation() {
        assert_eq!(Mode::CyclicTorque.code(), 10);
        assert_eq!(Mode::from_code(8), Some(Mode::CyclicPosition));
        assert_eq!(Mode::from_code(2), None);
        assert_eq!(Mode::CyclicTorque.supported_bit(), 0x200);
    }
}
