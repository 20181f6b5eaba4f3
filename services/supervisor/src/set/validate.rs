//! The process set's checks, run before anything starts: each process on
//! its own, then the set as a whole. The first problem found is the error.

use std::collections::BTreeSet;
use std::path::Path;

use super::*;

impl ProcessSet {
    /// Each process on its own, its name unique; the set's own settings;
    /// what each starts after; and the roles the set needs. The first
    /// problem found is the error.
    pub(super) fn validate(&self, path: &Path) -> Result<(), SetError> {
        let bad = |process: &str, message: String| SetError::Process {
            path: path.to_owned(),
            process: process.to_owned(),
            message,
        };
        let set_err = |message: String| SetError::Set {
            path: path.to_owned(),
            message,
        };
        let mut names = BTreeSet::new();
        for p in &self.processes {
            validate_name(&p.name, &mut names)
                .and_then(|()| p.validate())
                .map_err(|m| bad(&p.name, m))?;
        }
        self.validate_settings().map_err(set_err)?;
        self.validate_after(&names)
            .map_err(|(process, m)| bad(process, m))?;
        self.start_order()
            .map_err(|cycle| set_err(format!("`after` has a cycle through {cycle}")))?;
        self.validate_roles().map_err(set_err)?;
        self.validate_brakes().map_err(set_err)
    }

    /// The set's own settings: its restart policy, hang limit, real-time
    /// request for the supervisor, swap settings and recording.
    fn validate_settings(&self) -> Result<(), String> {
        validate_restart(&self.restart).map_err(|m| format!("`restart`: {m}"))?;
        if let Some(h) = &self.hang {
            validate_hang(h).map_err(|m| format!("`hang`: {m}"))?;
        }
        self.supervisor_realtime
            .validate()
            .map_err(|e| format!("`supervisor_realtime`: {e}"))?;
        self.swap.validate().map_err(|m| format!("`swap`: {m}"))?;
        let reserve_mb = self.disk.reserve_mb;
        if !(reserve_mb.is_finite() && reserve_mb >= 0.0) {
            return Err(format!(
                "`disk.reserve_mb` = {reserve_mb}: must be a number of MB, 0 or more"
            ));
        }
        self.validate_recording()
    }

    /// Every `after` names a process of the set (`names`); Err: the process
    /// and what is wrong.
    fn validate_after(&self, names: &BTreeSet<&str>) -> Result<(), (&str, String)> {
        for p in &self.processes {
            for dep in &p.after {
                if !names.contains(dep.as_str()) {
                    return Err((&p.name, format!("`after`: no process named `{dep}`")));
                }
            }
        }
        Ok(())
    }

    /// One tick owner, one emulator, one watchdog.
    fn validate_roles(&self) -> Result<(), String> {
        let owners = self.processes.iter().filter(|p| p.role.owns_tick()).count();
        if owners != 1 {
            return Err(format!(
                "needs exactly one tick owner (role plant or io), has {owners}"
            ));
        }
        for needed in [Role::Emulator, Role::Watchdog] {
            let count = self.processes.iter().filter(|p| p.role == needed).count();
            if count != 1 {
                return Err(format!("needs exactly one {needed:?} process, has {count}"));
            }
        }
        Ok(())
    }

    /// At most one active braking controller (slot 0) and one standby
    /// (slot 1), and a standby only beside an active one.
    fn validate_brakes(&self) -> Result<(), String> {
        let brakes = |standby: bool| {
            self.processes
                .iter()
                .filter(|p| p.role == Role::Brake && p.standby == standby)
                .count()
        };
        if brakes(false) > 1 {
            return Err(
                "starts at most one active braking controller (slot 0); `rig ctl swap-abs` adds a second, or name a `standby`"
                    .into(),
            );
        }
        if brakes(true) > 1 {
            return Err("names at most one standby braking controller (slot 1)".into());
        }
        if brakes(true) == 1 && brakes(false) == 0 {
            return Err(
                "has a standby braking controller but no active one to stand by for".into(),
            );
        }
        Ok(())
    }

    /// A set records (it has a logger) unless it says `recording = false`,
    /// and then it has none.
    fn validate_recording(&self) -> Result<(), String> {
        let logger = self.processes.iter().find(|p| p.role == Role::Logger);
        match (self.recording, logger) {
            (Some(false), Some(p)) => Err(format!(
                "says `recording = false` but starts logger `{}`",
                p.name
            )),
            (Some(false), None) | (_, Some(_)) => Ok(()),
            (_, None) => Err(
                "has no logger (a process with role \"logger\"): the run would record nothing and every result would be null; add one, or say `recording = false` to run without a recording"
                    .into(),
            ),
        }
    }
}

impl ProcessSpec {
    /// The process on its own: its binary, the death policy its role
    /// needs, its real-time request, restart policy and hang limit, and
    /// what its role allows.
    fn validate(&self) -> Result<(), String> {
        if self.binary.trim().is_empty() {
            return Err("`binary` is empty".into());
        }
        let must_stop = matches!(
            self.role,
            Role::Plant | Role::Io | Role::Emulator | Role::Watchdog
        );
        if must_stop && (self.on_death != OnDeath::SafeStop || !self.critical) {
            return Err(format!(
                "a {:?} process is critical with `on_death = \"safe-stop\"`: the rig cannot run without it",
                self.role
            ));
        }
        self.realtime
            .validate()
            .map_err(|e| format!("`realtime`: {e}"))?;
        if let Some(r) = &self.restart {
            validate_restart(r).map_err(|m| format!("`restart`: {m}"))?;
        }
        if let Some(h) = &self.hang {
            validate_hang(h).map_err(|m| format!("`hang`: {m}"))?;
        }
        if self.role == Role::Viewer && self.critical {
            return Err(
                "a viewer is never critical (`critical = false`): the run must not depend on who watches it"
                    .into(),
            );
        }
        if self.standby && self.role != Role::Brake {
            return Err("`standby` is for a braking controller (role brake)".into());
        }
        Ok(())
    }
}

/// A process's name: letters, digits and '-', not used before (`names`,
/// which takes it).
fn validate_name<'a>(name: &'a str, names: &mut BTreeSet<&'a str>) -> Result<(), String> {
    if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-') {
        return Err("`name` must be letters, digits and '-'".into());
    }
    if !names.insert(name) {
        return Err("`name` is used twice".into());
    }
    Ok(())
}

fn validate_hang(h: &HangLimit) -> Result<(), String> {
    if h.realtime_ms == 0 || h.lockstep_ms == 0 {
        return Err("`realtime_ms` and `lockstep_ms` must be positive".into());
    }
    Ok(())
}

fn validate_restart(r: &RestartPolicy) -> Result<(), String> {
    if !(r.window_s.is_finite() && r.window_s > 0.0) {
        return Err(format!("`window_s` must be positive, is {}", r.window_s));
    }
    if r.backoff_initial_ms > r.backoff_max_ms {
        return Err("`backoff_initial_ms` exceeds `backoff_max_ms`".into());
    }
    Ok(())
}
