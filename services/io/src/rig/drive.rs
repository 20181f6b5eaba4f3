//! The drive's CiA 402 power state machine, walked by the I/O process:
//! the bring-up before the run (shutdown, switch on, enable operation,
//! with a fault reset first if the drive is in Fault), the walk back after
//! a drive fault once the trip it caused is cleared, and the quick stop and
//! disable at the end. Every step is checked on the statusword and logged;
//! a step that does not happen within its time is refused, naming the
//! state the drive stayed in.

use std::time::{Duration, Instant};

use rig_can::CanBus;
use rig_can::rig::{DriveCommand, DriveState, controlword, describe_statusword, drive_mode};

use super::{CanRig, CanRigError};

/// How many fault resets the bring-up tries before it refuses.
const MAX_FAULT_RESETS: u32 = 3;

/// The controlword that takes the drive from `state` one step towards
/// Operation Enabled, and the command's name. `previous` is the word sent
/// last: the fault reset is an edge, so in Fault the words alternate.
pub(super) fn towards_operation(state: DriveState, previous: u16) -> (u16, &'static str) {
    use DriveState::*;
    match state {
        SwitchOnDisabled => (controlword::SHUTDOWN, "shutdown (0x0006)"),
        ReadyToSwitchOn => (controlword::SWITCH_ON, "switch on (0x0007)"),
        SwitchedOn | OperationEnabled => {
            (controlword::ENABLE_OPERATION, "enable operation (0x000F)")
        }
        Fault if previous & controlword::FAULT_RESET == 0 => {
            (controlword::FAULT_RESET, "fault reset (0x0080)")
        }
        // Bit 7 low first, so the reset's edge can rise; and from Quick Stop
        // Active or Not Ready the way on is through Switch On Disabled.
        Fault | FaultReactionActive | QuickStopActive | NotReadyToSwitchOn => {
            (controlword::DISABLE_VOLTAGE, "disable voltage (0x0000)")
        }
    }
}

/// The walk back to Operation Enabled after a drive fault, one step per
/// tick in the run (no waiting on the 1 kHz path).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Recovery {
    pub(super) started_tick: u64,
    /// The state the drive was last seen in and since when.
    pub(super) state: Option<DriveState>,
    pub(super) state_since_tick: u64,
    pub(super) last_word: u16,
    pub(super) last_command: &'static str,
}

impl<B: CanBus> CanRig<B> {
    /// A cycle holding the plate where it is (position mode, target the
    /// measured position) with `word`.
    fn hold_cycle(&mut self, word: u16) -> Result<Option<u16>, CanRigError> {
        let cmd = DriveCommand {
            controlword: word,
            mode: drive_mode::CYCLIC_SYNC_POSITION,
            target: self.measured_position_m,
            sync_counter: 0,
        };
        Ok(self.cycle(cmd)?.statusword)
    }

    /// The bring-up: walks the drive to Operation Enabled in cyclic
    /// synchronous position mode, holding the plate where it is. A drive
    /// in Fault is shown (state and statusword) and reset first. Each step
    /// must happen within `step_timeout`, or this refuses naming the state
    /// the drive stayed in and the command it did not follow.
    pub fn enable_drive(&mut self, step_timeout: Duration) -> Result<(), CanRigError> {
        self.outside_run = true;
        let mut word = controlword::DISABLE_VOLTAGE;
        let mut command = "disable voltage (0x0000)";
        let mut seen: Option<DriveState> = None;
        let mut since = Instant::now();
        let mut fault_resets = 0u32;
        loop {
            let status = self.hold_cycle(word)?;
            let state = status.and_then(DriveState::from_statusword);
            if state != seen || seen.is_none() && status.is_some() {
                since = Instant::now();
                match (state, status) {
                    (Some(s), Some(w)) if s.is_fault() => tracing::error!(
                        statusword = format_args!("{w:#06x}"),
                        "drive bring-up: the drive is in {} ({})",
                        s.name(),
                        describe_statusword(w)
                    ),
                    (Some(s), Some(w)) => tracing::info!(
                        statusword = format_args!("{w:#06x}"),
                        after = command,
                        "drive bring-up: {}",
                        s.name()
                    ),
                    _ => {}
                }
                seen = state;
            }
            if state == Some(DriveState::OperationEnabled) {
                self.drive_state = state;
                tracing::info!("drive bring-up: Operation Enabled, position mode, plate held");
                return Ok(());
            }
            if since.elapsed() >= step_timeout {
                return Err(drive_stuck(status, step_timeout, command));
            }
            if let Some(s) = state {
                let (next, name) = towards_operation(s, word);
                if next == controlword::FAULT_RESET {
                    fault_resets += 1;
                    if fault_resets > MAX_FAULT_RESETS {
                        return Err(CanRigError::DriveStuck {
                            state: describe_statusword(s.statusword()),
                            timeout: step_timeout,
                            after: "3 fault resets (0x0080)",
                        });
                    }
                    tracing::warn!(attempt = fault_resets, "drive bring-up: fault reset");
                }
                if next != word {
                    // A new command: its step has its own time.
                    since = Instant::now();
                }
                word = next;
                command = name;
            }
        }
    }

    /// The end: quick stop, then disable voltage, each checked on the
    /// statusword within `step_timeout` (the drive is then in Switch On
    /// Disabled, its power stage off). Before NMT stop.
    pub fn disable_drive(&mut self, step_timeout: Duration) -> Result<(), CanRigError> {
        self.outside_run = true;
        if self.ticked() {
            // The SYNC counter goes on from the run's last tick, as the
            // nodes expect.
            self.cycle_tick = self.tick + 1;
        }
        let steps: [(u16, &'static str, &[DriveState]); 2] = [
            (
                controlword::QUICK_STOP,
                "quick stop (0x0002)",
                &[DriveState::QuickStopActive, DriveState::SwitchOnDisabled],
            ),
            (
                controlword::DISABLE_VOLTAGE,
                "disable voltage (0x0000)",
                &[DriveState::SwitchOnDisabled],
            ),
        ];
        for (word, command, wanted) in steps {
            let since = Instant::now();
            loop {
                let cmd = DriveCommand {
                    controlword: word,
                    mode: drive_mode::CYCLIC_SYNC_VELOCITY,
                    target: 0.0,
                    sync_counter: 0,
                };
                let status = self.cycle(cmd)?.statusword;
                let state = status.and_then(DriveState::from_statusword);
                if let Some(s) = state.filter(|s| wanted.contains(s)) {
                    tracing::info!(after = command, "drive shutdown: {}", s.name());
                    self.drive_state = Some(s);
                    break;
                }
                if state.is_some_and(DriveState::is_fault) {
                    // A faulted drive has its power stage off already.
                    tracing::warn!(
                        "drive shutdown: the drive is in {}",
                        status.map_or_else(String::new, describe_statusword)
                    );
                    return Ok(());
                }
                if since.elapsed() >= step_timeout {
                    return Err(drive_stuck(status, step_timeout, command));
                }
            }
        }
        Ok(())
    }

    /// In the run, once the tick owner leaves the safe state: walk the
    /// drive back from where it is (a latched fault: the fault-reset edge
    /// first) to Operation Enabled, one step per tick, staying in the safe
    /// state meanwhile.
    pub(super) fn start_recovery(&mut self) {
        let state = self.held.statusword.and_then(DriveState::from_statusword);
        tracing::warn!(
            tick = self.tick,
            drive = self
                .held
                .statusword
                .map_or_else(|| "unknown".into(), describe_statusword),
            "trip cleared: walking the drive back to Operation Enabled (a fault: fault reset first)"
        );
        self.recovery = Some(Recovery {
            started_tick: self.tick,
            state,
            state_since_tick: self.tick,
            last_word: controlword::DISABLE_VOLTAGE,
            last_command: "disable voltage (0x0000)",
        });
    }

    /// The controlword of this tick's safe RPDO while the drive is walked
    /// back, or `None` when it is done (back in Operation Enabled: the
    /// safe state is left) or has failed (latched for the run).
    pub(super) fn recovery_step(&mut self) -> Option<u16> {
        let mut r = self.recovery?;
        let state = self.held.statusword.and_then(DriveState::from_statusword);
        if state != r.state {
            if let Some(s) = state {
                tracing::info!(
                    tick = self.tick,
                    after = r.last_command,
                    "drive: {}",
                    s.name()
                );
            }
            r.state = state;
            r.state_since_tick = self.tick;
        }
        // A recovery begun on a session's idle ticks goes on into a run's,
        // which count afresh from 0: its timeout counts from the run's first.
        if self.tick < r.state_since_tick {
            r.state_since_tick = self.tick;
            r.started_tick = self.tick;
        }
        if state == Some(DriveState::OperationEnabled) {
            tracing::warn!(
                tick = self.tick,
                ticks = self.tick - r.started_tick,
                "drive back in Operation Enabled: leaving the safe state"
            );
            self.recovery = None;
            self.safe = false;
            return None;
        }
        let timeout_ticks =
            (self.opts.drive_step_timeout.as_secs_f64() / self.opts.period_s).ceil() as u64;
        if self.tick - r.state_since_tick > timeout_ticks {
            tracing::error!(
                tick = self.tick,
                "drive stayed in {} for {:?} after {}: the safe state stays latched for the run",
                self.held
                    .statusword
                    .map_or_else(|| "no state".into(), describe_statusword),
                self.opts.drive_step_timeout,
                r.last_command
            );
            self.recovery = None;
            self.enter_link_safe_state(super::LinkCause::DriveNotEnabled);
            return None;
        }
        let (word, name) = match state {
            Some(s) => towards_operation(s, r.last_word),
            None => (controlword::DISABLE_VOLTAGE, "disable voltage (0x0000)"),
        };
        r.last_word = word;
        r.last_command = name;
        self.recovery = Some(r);
        Some(word)
    }
}

/// A step the drive did not take within `timeout` after `command`, with
/// the state it stayed in.
fn drive_stuck(
    status: Option<u16>,
    timeout: std::time::Duration,
    command: &'static str,
) -> CanRigError {
    CanRigError::DriveStuck {
        state: match status {
            Some(w) => describe_statusword(w),
            None => "no statusword (the drive does not answer)".into(),
        },
        timeout,
        after: command,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_walk_to_operation_enabled_is_shutdown_switch_on_enable_with_a_fault_reset_edge_first() {
        use DriveState::*;
        assert_eq!(towards_operation(SwitchOnDisabled, 0).0, 0x0006);
        assert_eq!(towards_operation(ReadyToSwitchOn, 0x0006).0, 0x0007);
        assert_eq!(towards_operation(SwitchedOn, 0x0007).0, 0x000F);
        // In Fault: bit 7 rises from low, and falls again before the next try.
        assert_eq!(towards_operation(Fault, 0x0000).0, 0x0080);
        assert_eq!(towards_operation(Fault, 0x0080).0, 0x0000);
        assert_eq!(towards_operation(QuickStopActive, 0x000F).0, 0x0000);
    }
}
