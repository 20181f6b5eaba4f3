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

/// CiA 402 controlword values the rig uses.
pub mod controlword {
    /// Switch on, enable voltage, quick stop off, enable operation.
    pub const ENABLE_OPERATION: u16 = 0x000F;
    /// Quick stop: bit 2 low, bit 1 high.
    pub const QUICK_STOP: u16 = 0x000B;

    pub fn is_quick_stop(word: u16) -> bool {
        word & 0b110 == 0b010
    }

    pub fn enables_operation(word: u16) -> bool {
        word & 0b1111 == 0b1111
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
