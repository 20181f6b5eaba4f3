//! The process set the supervisor runs, from a TOML file such as
//! `config/sets/offline.toml`: per process its binary, arguments, role,
//! criticality, what to do when it dies, what it starts after, and the
//! real-time settings it asks for. Validated before anything starts.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rig_msgs::role;
use rig_rt::RealtimeRequest;
use serde::{Deserialize, Serialize};

mod validate;

#[derive(Debug, thiserror::Error)]
pub enum SetError {
    #[error("reading process set {path}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("process set {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("process set {path}: process `{process}`: {message}")]
    Process {
        path: PathBuf,
        process: String,
        message: String,
    },
    #[error("process set {path}: {message}")]
    Set { path: PathBuf, message: String },
}

/// Rig mode requires every real-time setting; offline mode only warns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    Offline,
    Rig,
}

impl Mode {
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Offline => "offline",
            Mode::Rig => "rig",
        }
    }

    /// Rig mode requires the real-time settings; offline only warns.
    pub fn enforcement(self) -> rig_rt::Enforcement {
        match self {
            Mode::Rig => rig_rt::Enforcement::Require,
            Mode::Offline => rig_rt::Enforcement::Warn,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    Plant,
    Io,
    Emulator,
    Brake,
    Watchdog,
    Logger,
    /// The live view (`rig-viewer`): reads every topic, publishes nothing
    /// on iceoryx2, and no process waits for it. It beats (for the hang
    /// check) with a role code beyond the run's roles, so the watchdog
    /// never watches it; never critical.
    Viewer,
    /// A process outside the iceoryx2 set (e.g. the CAN-side peer in tests):
    /// no heartbeat, ready once spawned.
    Peer,
}

impl Role {
    /// The heartbeat role code, if the process beats.
    pub fn code(self) -> Option<u8> {
        match self {
            Role::Plant => Some(role::PLANT),
            Role::Io => Some(role::IO),
            Role::Emulator => Some(role::EMULATOR),
            Role::Brake => Some(role::BRAKE),
            Role::Watchdog => Some(role::WATCHDOG),
            Role::Logger => Some(role::LOGGER),
            Role::Viewer => Some(role::VIEWER),
            Role::Peer => None,
        }
    }

    pub fn owns_tick(self) -> bool {
        matches!(self, Role::Plant | Role::Io)
    }
}

/// What the supervisor does when the process dies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum OnDeath {
    /// Start it again (with backoff, at most `max_restarts` per window).
    Restart,
    /// Put the rig in its safe state and stop the set.
    SafeStop,
    /// Log it and go on (a test peer).
    Ignore,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RestartPolicy {
    /// Restarts allowed within `window_s`; after one more death the process
    /// stays down, with the death recorded (a dead braking controller then
    /// trips the watchdog's stale-command check).
    pub max_restarts: u32,
    pub window_s: f64,
    /// The first restart waits this long; each next one twice as long.
    pub backoff_initial_ms: u64,
    pub backoff_max_ms: u64,
}

/// How long a running process may go without a heartbeat while the set
/// waits on it before the supervisor takes it as hung, by clock; a hang is
/// then handled as a death (`services/supervisor/src/supervisor/hangs.rs`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct HangLimit {
    /// Realtime: every process beats each tick (1 ms). Above a loaded VM's
    /// longest wake-up delay (~100 ms), below the 0.5 s a rig engineer
    /// notices.
    pub realtime_ms: u64,
    /// Lockstep: the whole set waits for the slowest, so a long stall is
    /// normal on a loaded machine. Above the watchdog's 1 s lockstep wait
    /// (which names a missing output first), below the tick owner's 5 s
    /// `SAFETY_TIMEOUT` (so the hung process is named before the owner's
    /// own fail-safe takes the rig down unnamed).
    pub lockstep_ms: u64,
}

impl HangLimit {
    /// The limit of a `role` when neither the process nor the set names
    /// one: 250 ms realtime, 2 s lockstep; the logger 1 s and 5 s, since it
    /// runs without real-time priority, writes in batches, and a false hang
    /// would cost a recording gap for nothing (a lockstep owner gives up
    /// waiting for it after 2 s anyway); the viewer 2 s and 5 s: no one
    /// waits for it, and a viewer stalled for a second (a stopped client
    /// machine, a swapped-out terminal) should lose samples, not its
    /// clients' connections.
    pub fn default_for(role: Role) -> Self {
        match role {
            Role::Viewer => HangLimit {
                realtime_ms: 2000,
                lockstep_ms: 5000,
            },
            Role::Logger => HangLimit {
                realtime_ms: 1000,
                lockstep_ms: 5000,
            },
            _ => HangLimit {
                realtime_ms: 250,
                lockstep_ms: 2000,
            },
        }
    }

    pub fn for_clock(&self, clock: rig_node::process::Clock) -> std::time::Duration {
        let ms = match clock {
            rig_node::process::Clock::Realtime => self.realtime_ms,
            rig_node::process::Clock::Lockstep => self.lockstep_ms,
        };
        std::time::Duration::from_millis(ms)
    }
}

impl Default for RestartPolicy {
    fn default() -> Self {
        RestartPolicy {
            max_restarts: 3,
            window_s: 60.0,
            backoff_initial_ms: 20,
            backoff_max_ms: 1000,
        }
    }
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessSpec {
    pub name: String,
    /// A service of the `rig` executable (`rig-plant`, `rig-brake`, ...), a
    /// binary next to it (`rig-abs-next`), or a path.
    pub binary: String,
    #[serde(default)]
    pub args: Vec<String>,
    pub role: Role,
    /// A critical process cannot be lost: its death stops the set.
    pub critical: bool,
    pub on_death: OnDeath,
    /// Processes that must be ready before this one starts.
    #[serde(default)]
    pub after: Vec<String>,
    #[serde(default)]
    pub restart: Option<RestartPolicy>,
    #[serde(default)]
    pub realtime: RealtimeRequest,
    /// Whether it takes the set's `--config --scenario --clock --ipc-*`
    /// arguments (every rigstack service does).
    #[serde(default = "yes")]
    pub process_args: bool,
    /// Its own hang limit, in place of the set's `hang` or its role's.
    #[serde(default)]
    pub hang: Option<HangLimit>,
    /// A braking controller only: the standby (ros2_control's fallback
    /// controller). It runs from the start in slot 1, in shadow, and the
    /// watchdog applies it at the tick the active controller (slot 0)
    /// misses its deadline; a restarted controller becomes the new standby.
    #[serde(default)]
    pub standby: bool,
}

impl ProcessSpec {
    /// Whether it is started for each run (braking controllers, the logger
    /// and the viewer) rather than kept up with the set (tick owner,
    /// emulator, watchdog, peers, gateway). The viewer serves one run: its
    /// clients reconnect to the next run's.
    pub fn per_run(&self) -> bool {
        matches!(self.role, Role::Brake | Role::Logger | Role::Viewer)
    }

    /// The brake slot it publishes on from the start: the active
    /// controller 0, the standby 1; None for other roles.
    pub fn brake_slot(&self) -> Option<u8> {
        (self.role == Role::Brake).then_some(u8::from(self.standby))
    }
}

fn yes() -> bool {
    true
}

/// A controller `rig ctl swap-abs --controller NAME` can start.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSpec {
    pub binary: String,
    #[serde(default)]
    pub args: Vec<String>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessSet {
    pub mode: Mode,
    #[serde(default)]
    pub restart: RestartPolicy,
    /// The supervisor's own real-time settings: it must see a death within
    /// milliseconds even on a busy machine.
    #[serde(default)]
    pub supervisor_realtime: RealtimeRequest,
    /// The hang limit of every process without its own; without one, each
    /// role's default ([`HangLimit::default_for`]).
    #[serde(default)]
    pub hang: Option<HangLimit>,
    #[serde(rename = "process")]
    pub processes: Vec<ProcessSpec>,
    #[serde(default)]
    pub controllers: BTreeMap<String, ControllerSpec>,
    /// Whether the set records the run. A set without a logger must say
    /// `recording = false`, so that a run without results is chosen, not an
    /// oversight; the summary then says so.
    #[serde(default)]
    pub recording: Option<bool>,
    /// How `rig ctl swap-abs` judges a swapped-in controller.
    #[serde(default)]
    pub swap: SwapSettings,
    /// The room a session keeps on its disk.
    #[serde(default)]
    pub disk: DiskSettings,
}

/// The `[disk]` table: the free space a session keeps on its disk
/// (`crate::room`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct DiskSettings {
    /// `rig up` is refused below this much free space on its directory's
    /// disk, and `rig ctl status` warns once the disk falls below it, MB
    /// (10^6 bytes). 200 MB is some 15 realtime minutes of recording.
    pub reserve_mb: f64,
}

impl Default for DiskSettings {
    fn default() -> Self {
        DiskSettings { reserve_mb: 200.0 }
    }
}

impl DiskSettings {
    pub fn reserve_bytes(&self) -> u64 {
        (self.reserve_mb * 1e6) as u64
    }
}

/// The default of `[swap] ready_timeout_s` ([`SwapSettings::ready_timeout_s`]
/// says why).
pub const SWAP_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(5);

/// The `[swap]` table: how long a swapped-in controller has to start, and
/// which shadow agreement its switch needs.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SwapSettings {
    /// A swapped-in controller that has not beaten READY and published a
    /// shadow command within this long (or whose shadow output stops for
    /// this long) has failed: it is killed and its slot is free again. The
    /// active controller stays in control meanwhile, so waiting is safe; it
    /// only holds up the next swap. 5 s is some 25 times what a debug build
    /// takes to start on a loaded machine.
    pub ready_timeout_s: f64,
    /// The switch needs the candidate to run the same test sequence as the
    /// active controller (the same phase and supply pressure) on at least
    /// this fraction of its newest 100 compared ticks; one that has not
    /// within 500 is refused and retired. Every controller resumes the one
    /// running test, so a sound one agrees on every tick (measured: 1.0 for
    /// each controller of the shipped sets); one that disagrees runs another
    /// test (e.g. another supply pressure). 0.99 leaves a tick of rounding.
    /// 0 turns this gate off.
    pub min_sequence_agreement: f64,
    /// The switch needs the same valve states on at least this fraction of
    /// the newest 100 compared ticks. 0 (the default) turns this gate off:
    /// two sound ABS controllers cycle the valves out of step, and how often
    /// they agree depends on where in the stop the window falls (measured
    /// mid-stop: slip_regulator against rule_based 0.015 to 0.77, abs_next
    /// 0.18 to 0.44, rule_based against a fresh rule_based 0.58 to 0.75,
    /// while rule_based on another test at half the supply agreed on 0.95).
    /// A gate for a rebuilt binary of the same algorithm at most.
    pub min_valve_agreement: f64,
}

impl Default for SwapSettings {
    fn default() -> Self {
        SwapSettings {
            ready_timeout_s: SWAP_TIMEOUT.as_secs_f64(),
            min_sequence_agreement: 0.99,
            min_valve_agreement: 0.0,
        }
    }
}

impl SwapSettings {
    /// [`Self::ready_timeout_s`] as a duration (validated finite and
    /// positive at load).
    pub fn ready_timeout(&self) -> std::time::Duration {
        std::time::Duration::try_from_secs_f64(self.ready_timeout_s)
            .unwrap_or(std::time::Duration::MAX)
    }

    fn validate(&self) -> Result<(), String> {
        if !(self.ready_timeout_s.is_finite() && self.ready_timeout_s > 0.0) {
            return Err(format!(
                "`ready_timeout_s` must be positive, is {}",
                self.ready_timeout_s
            ));
        }
        for (key, value) in [
            ("min_sequence_agreement", self.min_sequence_agreement),
            ("min_valve_agreement", self.min_valve_agreement),
        ] {
            if !(0.0..=1.0).contains(&value) {
                return Err(format!("`{key}` must be within 0..=1, is {value}"));
            }
        }
        Ok(())
    }
}

impl ProcessSet {
    pub fn load(path: &Path) -> Result<ProcessSet, SetError> {
        let text = std::fs::read_to_string(path).map_err(|source| SetError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path)
    }

    pub fn parse(text: &str, path: &Path) -> Result<ProcessSet, SetError> {
        let set: ProcessSet = toml::from_str(text).map_err(|e| SetError::Parse {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        set.validate(path)?;
        Ok(set)
    }

    /// Whether the run is recorded (a logger runs).
    pub fn records(&self) -> bool {
        self.recording != Some(false)
    }

    /// Whether a standby braking controller runs from the start.
    pub fn has_standby(&self) -> bool {
        self.processes.iter().any(|p| p.standby)
    }

    /// The hang limit of `spec` under `clock`.
    pub fn hang_limit(
        &self,
        spec: &ProcessSpec,
        clock: rig_node::process::Clock,
    ) -> std::time::Duration {
        spec.hang
            .or(self.hang)
            .unwrap_or_else(|| HangLimit::default_for(spec.role))
            .for_clock(clock)
    }

    /// Indices in an order where every process comes after its `after`s;
    /// Err names a process on a cycle.
    pub fn start_order(&self) -> Result<Vec<usize>, String> {
        let index: BTreeMap<&str, usize> = self
            .processes
            .iter()
            .enumerate()
            .map(|(i, p)| (p.name.as_str(), i))
            .collect();
        let mut order = Vec::new();
        let mut state = vec![0u8; self.processes.len()]; // 0 new, 1 visiting, 2 done
        fn visit(
            i: usize,
            set: &ProcessSet,
            index: &BTreeMap<&str, usize>,
            state: &mut [u8],
            order: &mut Vec<usize>,
        ) -> Result<(), String> {
            match state[i] {
                2 => return Ok(()),
                1 => return Err(set.processes[i].name.clone()),
                _ => {}
            }
            state[i] = 1;
            for dep in &set.processes[i].after {
                if let Some(&j) = index.get(dep.as_str()) {
                    visit(j, set, index, state, order)?;
                }
            }
            state[i] = 2;
            order.push(i);
            Ok(())
        }
        for i in 0..self.processes.len() {
            visit(i, self, &index, &mut state, &mut order)?;
        }
        Ok(order)
    }

    pub fn restart_policy(&self, spec: &ProcessSpec) -> RestartPolicy {
        spec.restart.unwrap_or(self.restart)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
mode = "offline"
recording = false
[[process]]
name = "watchdog"
binary = "rig-watchdog"
role = "watchdog"
critical = true
on_death = "safe-stop"
[[process]]
name = "emulator"
binary = "rig-emulator"
role = "emulator"
critical = true
on_death = "safe-stop"
after = ["watchdog"]
[[process]]
name = "plant"
binary = "rig-plant"
role = "plant"
critical = true
on_death = "safe-stop"
after = ["emulator"]
"#;

    fn parse(text: &str) -> Result<ProcessSet, SetError> {
        ProcessSet::parse(text, Path::new("test.toml"))
    }

    #[test]
    fn processes_start_after_what_they_depend_on() {
        let set = parse(MINIMAL).expect("valid");
        let order: Vec<&str> = set
            .start_order()
            .expect("acyclic")
            .into_iter()
            .map(|i| set.processes[i].name.as_str())
            .collect();
        assert_eq!(order, ["watchdog", "emulator", "plant"]);
    }

    #[test]
    fn the_shipped_sets_are_valid() {
        for name in [
            "offline",
            "offline-standby",
            "rig",
            "offline-can-mem",
            "offline-vcan",
            "offline-live",
        ] {
            let path = PathBuf::from(format!(
                "{}/../../config/sets/{name}.toml",
                env!("CARGO_MANIFEST_DIR")
            ));
            ProcessSet::load(&path).unwrap_or_else(|e| panic!("{name}: {e}"));
        }
    }

    #[test]
    fn a_restarting_emulator_is_refused_naming_the_process() {
        let text = MINIMAL.replacen(
            "role = \"emulator\"\ncritical = true\non_death = \"safe-stop\"",
            "role = \"emulator\"\ncritical = true\non_death = \"restart\"",
            1,
        );
        let e = parse(&text).expect_err("refused").to_string();
        assert!(e.contains("`emulator`") && e.contains("safe-stop"), "{e}");
    }

    #[test]
    fn a_dependency_cycle_is_refused() {
        let text = MINIMAL.replacen(
            "binary = \"rig-watchdog\"",
            "binary = \"rig-watchdog\"\nafter = [\"plant\"]",
            1,
        );
        let e = parse(&text).expect_err("refused").to_string();
        assert!(e.contains("cycle"), "{e}");
    }

    #[test]
    fn an_unknown_dependency_and_an_unknown_key_are_refused() {
        let text = MINIMAL.replacen("after = [\"watchdog\"]", "after = [\"wachdog\"]", 1);
        let e = parse(&text).expect_err("refused").to_string();
        assert!(e.contains("no process named `wachdog`"), "{e}");
        let text = MINIMAL.replacen("critical = true", "critical = true\npriority = 3", 1);
        let e = parse(&text).expect_err("refused").to_string();
        assert!(e.contains("priority"), "{e}");
    }

    #[test]
    fn a_bad_real_time_priority_is_refused_naming_the_process() {
        let text = MINIMAL.replacen(
            "on_death = \"safe-stop\"\nafter = [\"watchdog\"]",
            "on_death = \"safe-stop\"\nafter = [\"watchdog\"]\nrealtime = { sched_fifo_priority = 0 }",
            1,
        );
        let e = parse(&text).expect_err("refused").to_string();
        assert!(e.contains("`emulator`") && e.contains("realtime"), "{e}");
    }

    const BRAKE: &str = "\n[[process]]\nname = \"brake\"\nbinary = \"rig-brake\"\nrole = \"brake\"\ncritical = false\non_death = \"restart\"\n";
    const STANDBY: &str = "\n[[process]]\nname = \"brake-standby\"\nbinary = \"rig-brake\"\nrole = \"brake\"\nstandby = true\ncritical = false\non_death = \"restart\"\n";

    #[test]
    fn a_standby_controller_runs_in_slot_one_beside_the_active_one_in_slot_zero() {
        let set = parse(&format!("{MINIMAL}{BRAKE}{STANDBY}")).expect("valid");
        assert!(set.has_standby());
        let slot = |name: &str| {
            set.processes
                .iter()
                .find(|p| p.name == name)
                .and_then(ProcessSpec::brake_slot)
        };
        assert_eq!((slot("brake"), slot("brake-standby")), (Some(0), Some(1)));
        assert_eq!(slot("plant"), None);
        assert!(
            !parse(&format!("{MINIMAL}{BRAKE}"))
                .expect("valid")
                .has_standby()
        );
    }

    #[test]
    fn a_standby_alone_two_standbys_or_a_standby_of_another_role_are_refused() {
        let e = parse(&format!("{MINIMAL}{STANDBY}"))
            .expect_err("refused")
            .to_string();
        assert!(e.contains("no active one"), "{e}");
        let second = STANDBY.replace("brake-standby", "brake-standby2");
        let e = parse(&format!("{MINIMAL}{BRAKE}{STANDBY}{second}"))
            .expect_err("refused")
            .to_string();
        assert!(e.contains("at most one standby"), "{e}");
        let text = MINIMAL.replacen(
            "role = \"emulator\"",
            "role = \"emulator\"\nstandby = true",
            1,
        );
        let e = parse(&text).expect_err("refused").to_string();
        assert!(e.contains("`emulator`") && e.contains("standby"), "{e}");
    }

    #[test]
    fn hang_limits_come_from_the_process_else_the_set_and_must_be_positive() {
        use rig_node::process::Clock;
        use std::time::Duration;
        let text = format!("{MINIMAL}\n[hang]\nrealtime_ms = 300\nlockstep_ms = 4000\n").replacen(
            "role = \"watchdog\"",
            "role = \"watchdog\"\nhang = { realtime_ms = 5000, lockstep_ms = 60000 }",
            1,
        );
        let set = parse(&text).expect("valid");
        let limit = |name: &str, clock| {
            let spec = set
                .processes
                .iter()
                .find(|p| p.name == name)
                .expect("there");
            set.hang_limit(spec, clock)
        };
        assert_eq!(
            limit("watchdog", Clock::Realtime),
            Duration::from_millis(5000)
        );
        assert_eq!(
            limit("emulator", Clock::Realtime),
            Duration::from_millis(300)
        );
        assert_eq!(
            limit("emulator", Clock::Lockstep),
            Duration::from_millis(4000)
        );
        let defaults = parse(&format!("{MINIMAL}{BRAKE}")).expect("valid");
        let default_of = |name: &str| {
            let spec = defaults
                .processes
                .iter()
                .find(|p| p.name == name)
                .expect("there");
            defaults.hang_limit(spec, Clock::Realtime)
        };
        assert_eq!(default_of("plant"), Duration::from_millis(250));
        assert_eq!(default_of("brake"), Duration::from_millis(250));
        let e = parse(&text.replace("realtime_ms = 300", "realtime_ms = 0"))
            .expect_err("refused")
            .to_string();
        assert!(e.contains("`hang`"), "{e}");
    }

    #[test]
    fn a_set_without_a_logger_is_refused_unless_it_says_recording_false() {
        let text = MINIMAL.replacen("recording = false\n", "", 1);
        let e = parse(&text).expect_err("refused").to_string();
        assert!(
            e.contains("no logger") && e.contains("recording = false"),
            "{e}"
        );
        let set = parse(MINIMAL).expect("recording = false is a choice");
        assert!(!set.records());
        let text = MINIMAL.replacen("recording = false", "recording = true", 1);
        assert!(parse(&text).is_err(), "recording = true needs a logger");
        let text = format!(
            "{MINIMAL}\n[[process]]\nname = \"logger\"\nbinary = \"rig-logger\"\nrole = \"logger\"\ncritical = false\non_death = \"restart\"\n"
        );
        let e = parse(&text).expect_err("refused").to_string();
        assert!(e.contains("starts logger `logger`"), "{e}");
    }

    #[test]
    fn swap_settings_default_to_a_sequence_gate_and_are_checked() {
        let set = parse(MINIMAL).expect("valid");
        assert_eq!(set.swap, SwapSettings::default());
        let text = format!("{MINIMAL}\n[swap]\nmin_valve_agreement = 1.5\n");
        let e = parse(&text).expect_err("refused").to_string();
        assert!(e.contains("min_valve_agreement"), "{e}");
        let text = format!("{MINIMAL}\n[swap]\nready_timeout_s = 0.0\n");
        assert!(parse(&text).is_err());
        let text = format!("{MINIMAL}\n[swap]\nready_timeout_s = 1.5\n");
        let set = parse(&text).expect("valid");
        assert_eq!(set.swap.ready_timeout().as_millis(), 1500);
        assert_eq!(set.swap.min_sequence_agreement, 0.99, "the rest default");
    }

    const VIEWER: &str = "\n[[process]]\nname = \"viewer\"\nbinary = \"rig-viewer\"\nrole = \"viewer\"\ncritical = false\non_death = \"restart\"\n";

    #[test]
    fn a_viewer_beats_outside_the_watched_roles_with_a_long_hang_limit_and_is_never_critical() {
        use rig_node::process::Clock;
        let set = parse(&format!("{MINIMAL}{VIEWER}")).expect("valid");
        let viewer = set
            .processes
            .iter()
            .find(|p| p.name == "viewer")
            .expect("there");
        assert_eq!(viewer.role.code(), Some(role::VIEWER));
        assert!(
            usize::from(role::VIEWER) >= role::COUNT,
            "beyond the watchdog's roles"
        );
        assert_eq!(set.hang_limit(viewer, Clock::Realtime).as_millis(), 2000);
        assert_eq!(set.hang_limit(viewer, Clock::Lockstep).as_millis(), 5000);
        let critical = VIEWER.replace("critical = false", "critical = true");
        let e = parse(&format!("{MINIMAL}{critical}"))
            .expect_err("refused")
            .to_string();
        assert!(
            e.contains("`viewer`") && e.contains("never critical"),
            "{e}"
        );
    }

    #[test]
    fn two_tick_owners_are_refused() {
        let text = format!(
            "{MINIMAL}\n[[process]]\nname = \"io\"\nbinary = \"rig-io\"\nrole = \"io\"\ncritical = true\non_death = \"safe-stop\"\n"
        );
        let e = parse(&text).expect_err("refused").to_string();
        assert!(e.contains("exactly one tick owner"), "{e}");
    }
}
