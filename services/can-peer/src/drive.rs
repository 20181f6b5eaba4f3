//! The simulated drive's CiA 402 power state machine ([`Drive402`]): it
//! changes state only on the controlword the standard gives for the state
//! it is in, follows its reference only in Operation Enabled, and latches a
//! fault until the rising edge of the fault-reset bit.

use rig_can::rig::DriveState;
use rig_can::rig::controlword::{self, Command};

/// The drive's power state machine (CiA 402-2, figure 16), applied once per
/// SYNC to the controlword of the newest RPDO, as a drive does with a
/// synchronous RPDO.
#[derive(Debug, Clone)]
pub struct Drive402 {
    state: DriveState,
    /// The controlword applied at the last SYNC (for the fault-reset edge).
    last_controlword: u16,
    /// A drive whose power stage never gets ready: Shutdown is ignored in
    /// Switch On Disabled (a test fault).
    stuck_switch_on_disabled: bool,
    /// Every state entered, in order, starting with the first.
    history: Vec<DriveState>,
    fault_resets: u64,
}

impl Drive402 {
    /// A drive after power-on: its initialisation done, in Switch On
    /// Disabled (transitions 0 and 1 are the drive's own).
    pub fn new(stuck_switch_on_disabled: bool) -> Self {
        Drive402 {
            state: DriveState::SwitchOnDisabled,
            last_controlword: controlword::DISABLE_VOLTAGE,
            stuck_switch_on_disabled,
            history: vec![DriveState::SwitchOnDisabled],
            fault_resets: 0,
        }
    }

    pub fn state(&self) -> DriveState {
        self.state
    }

    /// Only in Operation Enabled does the drive follow its reference.
    pub fn operating(&self) -> bool {
        self.state == DriveState::OperationEnabled
    }

    /// Every state entered so far, the first included.
    pub fn history(&self) -> &[DriveState] {
        &self.history
    }

    pub fn fault_resets(&self) -> u64 {
        self.fault_resets
    }

    fn enter(&mut self, state: DriveState) {
        if state != self.state {
            self.state = state;
            self.history.push(state);
        }
    }

    /// An internal fault (over current, following error, ...): the fault
    /// reaction starts at once (transition 13).
    pub fn fault(&mut self) {
        if !self.state.is_fault() {
            self.enter(DriveState::FaultReactionActive);
        }
    }

    /// One SYNC: the fault reaction completes (transition 14), then the
    /// controlword `word` is applied (`None`: no RPDO received yet).
    pub fn on_sync(&mut self, word: Option<u16>) {
        use DriveState::*;
        if self.state == FaultReactionActive {
            self.enter(Fault);
            return;
        }
        let Some(word) = word else {
            return;
        };
        let edge = word & controlword::FAULT_RESET != 0
            && self.last_controlword & controlword::FAULT_RESET == 0;
        self.last_controlword = word;
        if self.state == Fault {
            // Only the fault reset's rising edge leaves Fault (15).
            if edge {
                self.fault_resets += 1;
                self.enter(SwitchOnDisabled);
            }
            return;
        }
        if word & controlword::FAULT_RESET != 0 {
            // Bit 7 high outside Fault is no command.
            return;
        }
        let Some(command) = controlword::command(word) else {
            return;
        };
        let next = match (self.state, command) {
            (SwitchOnDisabled, Command::Shutdown) if !self.stuck_switch_on_disabled => {
                ReadyToSwitchOn
            }
            (ReadyToSwitchOn, Command::SwitchOn) => SwitchedOn,
            (ReadyToSwitchOn, Command::DisableVoltage | Command::QuickStop) => SwitchOnDisabled,
            (SwitchedOn, Command::EnableOperation) => OperationEnabled,
            (SwitchedOn, Command::Shutdown) => ReadyToSwitchOn,
            (SwitchedOn, Command::DisableVoltage | Command::QuickStop) => SwitchOnDisabled,
            (OperationEnabled, Command::SwitchOn) => SwitchedOn,
            (OperationEnabled, Command::Shutdown) => ReadyToSwitchOn,
            (OperationEnabled, Command::DisableVoltage) => SwitchOnDisabled,
            (OperationEnabled, Command::QuickStop) => QuickStopActive,
            (QuickStopActive, Command::DisableVoltage) => SwitchOnDisabled,
            (QuickStopActive, Command::EnableOperation) => OperationEnabled,
            (state, _) => state,
        };
        self.enter(next);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use DriveState::*;

    fn walk(drive: &mut Drive402, words: &[u16]) -> Vec<DriveState> {
        words
            .iter()
            .map(|w| {
                drive.on_sync(Some(*w));
                drive.state()
            })
            .collect()
    }

    #[test]
    fn the_drive_reaches_operation_enabled_only_through_shutdown_and_switch_on() {
        let mut d = Drive402::new(false);
        // Today's controlword from the first cycle does nothing.
        assert_eq!(walk(&mut d, &[0x000F, 0x000F]), [SwitchOnDisabled; 2]);
        assert_eq!(
            walk(&mut d, &[0x0006, 0x000F, 0x0007, 0x000F]),
            [
                ReadyToSwitchOn,
                ReadyToSwitchOn,
                SwitchedOn,
                OperationEnabled
            ]
        );
        assert!(d.operating());
        assert_eq!(
            walk(&mut d, &[0x0002, 0x0000]),
            [QuickStopActive, SwitchOnDisabled]
        );
    }

    #[test]
    fn a_fault_stays_latched_until_the_fault_reset_bit_rises() {
        let mut d = Drive402::new(false);
        walk(&mut d, &[0x0006, 0x0007, 0x000F]);
        d.fault();
        assert_eq!(d.state(), FaultReactionActive);
        assert_eq!(walk(&mut d, &[0x000F]), [Fault]);
        // Held high from before, or any other command: still Fault.
        assert_eq!(walk(&mut d, &[0x000F, 0x0006, 0x0000]), [Fault; 3]);
        assert_eq!(walk(&mut d, &[0x0080]), [SwitchOnDisabled]);
        assert_eq!(d.fault_resets(), 1);
        assert_eq!(
            d.history(),
            [
                SwitchOnDisabled,
                ReadyToSwitchOn,
                SwitchedOn,
                OperationEnabled,
                FaultReactionActive,
                Fault,
                SwitchOnDisabled
            ]
        );
    }

    #[test]
    fn a_stuck_drive_ignores_shutdown_in_switch_on_disabled() {
        let mut d = Drive402::new(true);
        assert_eq!(walk(&mut d, &[0x0006; 5]), [SwitchOnDisabled; 5]);
    }

    #[test]
    fn every_state_reports_a_statusword_that_decodes_to_it() {
        for s in [
            NotReadyToSwitchOn,
            SwitchOnDisabled,
            ReadyToSwitchOn,
            SwitchedOn,
            OperationEnabled,
            QuickStopActive,
            FaultReactionActive,
            Fault,
        ] {
            assert_eq!(
                DriveState::from_statusword(s.statusword()),
                Some(s),
                "{s:?}"
            );
            // Bits above the state's (internal limit, end stop) do not matter.
            assert_eq!(
                DriveState::from_statusword(s.statusword() | 0x4800),
                Some(s)
            );
        }
    }
}
