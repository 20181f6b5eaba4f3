//! CANopen (CiA 301 and CiA 402) numbers the rig's map uses: the SYNC
//! counter, NMT commands and states, the drive's controlword, statusword and
//! modes, and the node ids.

/// The SYNC counter runs 1..=240 (CiA 301 overflow value 240).
pub const SYNC_COUNTER_OVERFLOW: u8 = 240;

/// The SYNC counter of tick `tick`: `tick mod 240 + 1`.
pub fn sync_counter(tick: u64) -> u8 {
    (tick % u64::from(SYNC_COUNTER_OVERFLOW)) as u8 + 1
}

/// CiA 301 NMT command specifiers and states.
pub mod nmt {
    pub const START: u8 = 1;
    pub const STOP: u8 = 2;
    pub const ENTER_PRE_OPERATIONAL: u8 = 128;
    pub const RESET_NODE: u8 = 129;
    pub const RESET_COMMUNICATION: u8 = 130;
    /// The node id that addresses every node.
    pub const ALL_NODES: u8 = 0;

    pub mod state {
        pub const BOOT_UP: u8 = 0;
        pub const STOPPED: u8 = 4;
        pub const OPERATIONAL: u8 = 5;
        pub const PRE_OPERATIONAL: u8 = 127;
    }
}

/// CiA 402 controlword values the rig uses (object 0x6040; the commands of
/// the power state machine, CiA 402-2 table 33).
pub mod controlword {
    /// Disable voltage: bits 0..3 low; to Switch On Disabled from any
    /// enabled state (transitions 7, 9, 10, 12).
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    /// Shutdown: enable voltage and quick stop off, not switched on
    /// (transitions 2, 6, 8).
    pub const SHUTDOWN: u16 = 0x0006;
    /// Switch on (transition 3), and disable operation from Operation
    /// Enabled (transition 5).
    pub const SWITCH_ON: u16 = 0x0007;
    /// Switch on, enable voltage, quick stop off, enable operation
    /// (transition 4; 16 from Quick Stop Active).
    pub const ENABLE_OPERATION: u16 = 0x000F;
    /// Quick stop: bit 2 low, bit 1 high (transition 11: Operation Enabled
    /// to Quick Stop Active).
    pub const QUICK_STOP: u16 = 0x0002;
    /// Fault reset: its rising edge (bit 7) leaves Fault (transition 15).
    pub const FAULT_RESET: u16 = 0x0080;

    pub fn is_quick_stop(word: u16) -> bool {
        word & 0b110 == 0b010
    }

    pub fn enables_operation(word: u16) -> bool {
        word & 0b1111 == 0b1111
    }

    /// The power state machine's command a controlword gives (bit 7, the
    /// fault reset, is an edge and is the caller's to detect).
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum Command {
        Shutdown,
        SwitchOn,
        EnableOperation,
        DisableVoltage,
        QuickStop,
    }

    /// Decodes bits 0..3 (CiA 402-2 table 33); `None`: no command the
    /// standard defines (then the drive stays where it is).
    pub fn command(word: u16) -> Option<Command> {
        if word & 0b0010 == 0 {
            Some(Command::DisableVoltage)
        } else if word & 0b0110 == 0b0010 {
            Some(Command::QuickStop)
        } else if word & 0b0111 == 0b0110 {
            Some(Command::Shutdown)
        } else if word & 0b1111 == 0b0111 {
            Some(Command::SwitchOn)
        } else if word & 0b1111 == 0b1111 {
            Some(Command::EnableOperation)
        } else {
            None
        }
    }
}

/// The CiA 402 power state a statusword (0x6041) shows, by the standard's
/// masks (CiA 402-2 table 30).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveState {
    NotReadyToSwitchOn,
    SwitchOnDisabled,
    ReadyToSwitchOn,
    SwitchedOn,
    OperationEnabled,
    QuickStopActive,
    FaultReactionActive,
    Fault,
}

impl DriveState {
    /// The state of a statusword; `None` for a pattern no state has.
    pub fn from_statusword(word: u16) -> Option<DriveState> {
        use DriveState::*;
        // xxxx xxxx x0xx 0000 and friends: bits 0-3 and 6 (mask 0x4F), or
        // with bit 5 as well (mask 0x6F) where the standard needs it.
        Some(match (word & 0x4F, word & 0x6F) {
            (0x00, _) => NotReadyToSwitchOn,
            (0x40, _) => SwitchOnDisabled,
            (0x0F, _) => FaultReactionActive,
            (0x08, _) => Fault,
            (_, 0x21) => ReadyToSwitchOn,
            (_, 0x23) => SwitchedOn,
            (_, 0x27) => OperationEnabled,
            (_, 0x07) => QuickStopActive,
            _ => return None,
        })
    }

    /// The statusword of the state (bits 0-6; voltage enabled where the
    /// power stage has voltage), as a drive reports it.
    pub fn statusword(self) -> u16 {
        use DriveState::*;
        match self {
            NotReadyToSwitchOn => 0x0000,
            SwitchOnDisabled => 0x0040,
            ReadyToSwitchOn => 0x0031,
            SwitchedOn => 0x0033,
            OperationEnabled => 0x0037,
            QuickStopActive => 0x0017,
            FaultReactionActive => 0x001F,
            Fault => 0x0008,
        }
    }

    /// The state's name as CiA 402 writes it (for logs and refusals).
    pub fn name(self) -> &'static str {
        use DriveState::*;
        match self {
            NotReadyToSwitchOn => "Not Ready To Switch On",
            SwitchOnDisabled => "Switch On Disabled",
            ReadyToSwitchOn => "Ready To Switch On",
            SwitchedOn => "Switched On",
            OperationEnabled => "Operation Enabled",
            QuickStopActive => "Quick Stop Active",
            FaultReactionActive => "Fault Reaction Active",
            Fault => "Fault",
        }
    }

    /// Fault or Fault Reaction Active: the statusword's fault bit.
    pub fn is_fault(self) -> bool {
        matches!(self, DriveState::Fault | DriveState::FaultReactionActive)
    }
}

/// The name of the state a statusword shows, or the word itself.
pub fn describe_statusword(word: u16) -> String {
    match DriveState::from_statusword(word) {
        Some(s) => format!("{} ({word:#06x})", s.name()),
        None => format!("no CiA 402 state ({word:#06x})"),
    }
}

/// CiA 402 statusword bits the rig reads.
pub mod statusword {
    pub const READY_TO_SWITCH_ON: u16 = 1 << 0;
    pub const SWITCHED_ON: u16 = 1 << 1;
    pub const OPERATION_ENABLED: u16 = 1 << 2;
    pub const FAULT: u16 = 1 << 3;
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    /// Set while quick stop is *not* active.
    pub const QUICK_STOP_OFF: u16 = 1 << 5;
    /// Internal limit active: the drive is limiting its force.
    pub const INTERNAL_LIMIT: u16 = 1 << 11;
    /// Manufacturer-specific: an end-stop switch is made.
    pub const END_STOP: u16 = 1 << 14;
    /// "Operation enabled" state.
    pub const OPERATING: u16 =
        READY_TO_SWITCH_ON | SWITCHED_ON | OPERATION_ENABLED | VOLTAGE_ENABLED | QUICK_STOP_OFF;
    /// "Quick stop active" state.
    pub const QUICK_STOP_ACTIVE: u16 =
        READY_TO_SWITCH_ON | SWITCHED_ON | OPERATION_ENABLED | VOLTAGE_ENABLED;
}

/// CiA 402 modes of operation (object 0x6060) the drive runs in.
pub mod drive_mode {
    pub const CYCLIC_SYNC_POSITION: u8 = 8;
    pub const CYCLIC_SYNC_VELOCITY: u8 = 9;
}

/// The rig's CANopen nodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Node {
    Drive,
    Daq,
    Valves,
}

impl Node {
    pub const ALL: [Node; 3] = [Node::Drive, Node::Daq, Node::Valves];

    pub fn node_id(self) -> u8 {
        match self {
            Node::Drive => 1,
            Node::Daq => 2,
            Node::Valves => 3,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Node::Drive => "drive",
            Node::Daq => "daq",
            Node::Valves => "valves",
        }
    }
}
