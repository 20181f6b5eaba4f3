//! Hangs: a process that stops beating while the set waits on it is hung,
//! and a hang is handled like a death. A stopped (SIGSTOP) or wedged
//! process keeps its pid and its iceoryx2 node, so only its heartbeats
//! show it.
//!
//! Who is hung: every process beats while it waits as well as per frame
//! (the lockstep owner's idle beat in `rig_tick`, the frame loop's in
//! `rig_node::process::for_each_frame`, the watchdog's), so a process that
//! falls silent is stuck itself, not waiting on a stuck one. As a guard:
//! - the tick owner waits on no one in realtime (it beats every tick): a
//!   silent owner is hung;
//! - any other process is hung only while it is owed work: the owner,
//!   still beating, has completed a tick the process has not handled past
//!   (its last beat's tick is not past the owner's).
//!
//! Silent means no beat for longer than the process's hang limit
//! (`HangLimit` in the set: by default 250 ms realtime, 2 s lockstep; the
//! logger 1 s and 5 s).
//!
//! Silent is not yet hung: a loaded machine can starve a process that asks
//! for no real-time priority for longer than that. `/proc/PID/stat` tells
//! them apart ([`judge`]): stopped (`T`) or asleep while owed work is hung;
//! runnable (`R`) is hung only if it had the CPU for at least half of a
//! further half-limit (it spins), and starved otherwise (watched on).
//!
//! What follows:
//! - the tick owner: SAFE_STOP (`safe_stop` = it, cause `hung`). It is left
//!   running: when it resumes it finds SAFE_STOP, holds the actuator,
//!   releases the brake, records one tick of it and ends the run, which is
//!   the one safe way down for the process that drives the rig. If it is
//!   still silent [`OWNER_HANG_GRACE`] later it is killed (its death then
//!   takes the death path);
//! - any other process is killed (SIGKILL) and its death policy applies
//!   with the death detected by `heartbeat`: the emulator and the watchdog
//!   stop the set safely (cause `hung`), the logger and a braking
//!   controller restart (a recording gap; the standby, if any, has already
//!   taken over the brake). A non-critical process never trips the test.

use std::time::{Duration, Instant};

use anyhow::Result;
use rig_msgs::{Heartbeat, process_state, run_command};

use super::Supervisor;
use super::deaths::{DETECTED_BY_HEARTBEAT, DeathRecord};

/// How long a hung tick owner gets, after the SAFE_STOP, to come back and
/// end the run in its safe state before it is killed.
pub const OWNER_HANG_GRACE: Duration = Duration::from_secs(5);

/// A silent process's main thread as `/proc/PID/stat` shows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProcSample {
    /// The state letter: `R` runnable, `S`/`D` asleep, `T` stopped, ...
    pub state: char,
    /// CPU time used so far (user + system).
    pub cpu: Duration,
}

/// Reads `/proc/PID/stat`; None if the process is gone or unreadable.
fn proc_sample(pid: u32) -> Option<ProcSample> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name may hold spaces and parentheses: fields follow the
    // last ')'. Then: state, ppid, ... utime (the 12th), stime (the 13th).
    let fields: Vec<&str> = text
        .get(text.rfind(')')? + 1..)?
        .split_whitespace()
        .collect();
    let state = fields.first()?.chars().next()?;
    let ticks = |i: usize| fields.get(i).and_then(|f| f.parse::<u64>().ok());
    // SAFETY: sysconf reads a constant of the system.
    let per_s = u64::try_from(unsafe { libc::sysconf(libc::_SC_CLK_TCK) })
        .ok()
        .filter(|&t| t > 0)?;
    let total = ticks(11)?.saturating_add(ticks(12)?);
    Some(ProcSample {
        state,
        cpu: Duration::from_micros(total.saturating_mul(1_000_000) / per_s),
    })
}

/// What a process silent past its limit is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Hung,
    /// Runnable, but it hardly had the CPU: the machine is loaded.
    Starved,
    /// Runnable: look again after a further half-limit.
    Watch,
}

/// Judges a process silent past `limit` by its state `now` and, if it was
/// runnable when first found silent, by that sample (`first`, taken then).
pub fn judge(
    first: Option<(Instant, ProcSample)>,
    now: (Instant, ProcSample),
    limit: Duration,
) -> Verdict {
    if now.1.state != 'R' {
        // Stopped, or asleep although the set waits on it.
        return Verdict::Hung;
    }
    let Some((at, sample)) = first else {
        return Verdict::Watch;
    };
    let elapsed = now.0.saturating_duration_since(at);
    if elapsed < limit / 2 {
        return Verdict::Watch;
    }
    if now.1.cpu.saturating_sub(sample.cpu) >= elapsed / 2 {
        Verdict::Hung
    } else {
        Verdict::Starved
    }
}

/// A process's heartbeats as the hang check sees them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Beats {
    /// The tick and state of its newest beat.
    pub tick: u64,
    pub state: u8,
    /// Since its newest beat arrived.
    pub silent: Duration,
    /// Its hang limit.
    pub limit: Duration,
}

impl Beats {
    /// Beating READY or RUNNING: a READY beat during the run is a process
    /// that waits for its first frame (a restarted one), idle-beating.
    fn running(&self) -> bool {
        matches!(self.state, process_state::READY | process_state::RUNNING)
    }

    fn beating(&self) -> bool {
        self.silent <= self.limit
    }
}

/// Whether the tick owner, beating as `owner`, is hung.
pub fn owner_hung(owner: &Beats) -> bool {
    owner.running() && !owner.beating()
}

/// Whether a process other than the tick owner, beating as `process`, is
/// hung: running, silent past its limit, and owed work by an owner that
/// still beats.
pub fn process_hung(process: &Beats, owner: Option<&Beats>) -> bool {
    process.running()
        && !process.beating()
        && owner.is_some_and(|o| o.running() && o.beating() && process.tick <= o.tick)
}

/// When each process's newest beat arrived, and the owner's hang.
#[derive(Debug, Default)]
pub(super) struct HangWatch {
    /// By process index: the pid and beat counter last seen, and when.
    seen: Vec<Option<Seen>>,
    /// The tick owner was found hung then; SAFE_STOP is out.
    owner_hung_at: Option<Instant>,
    /// By process index: found silent and runnable then, with its sample.
    runnable: Vec<Option<(Instant, ProcSample)>>,
}

#[derive(Debug, Clone, Copy)]
struct Seen {
    pid: Option<u32>,
    counter: u64,
    at: Instant,
}

impl HangWatch {
    /// Notes process `index`'s newest beat (`beat`, of process `pid`) at
    /// `now`; returns how long it has been silent, counted from `since` at
    /// the earliest (the start of the run).
    fn silent(
        &mut self,
        index: usize,
        pid: Option<u32>,
        beat: &Heartbeat,
        now: Instant,
        since: Instant,
    ) -> Duration {
        if self.seen.len() <= index {
            self.seen.resize(index + 1, None);
        }
        let entry = &mut self.seen[index];
        let changed = entry.is_none_or(|s| s.pid != pid || s.counter != beat.counter);
        if changed {
            *entry = Some(Seen {
                pid,
                counter: beat.counter,
                at: now,
            });
            if let Some(r) = self.runnable.get_mut(index) {
                *r = None;
            }
        }
        let at = entry.map_or(now, |s| s.at).max(since);
        now.saturating_duration_since(at)
    }

    /// Whether process `index` (`pid`), silent past `limit`, is hung, by
    /// /proc ([`judge`]). Unreadable: hung (it is silent, and cannot be
    /// shown starved).
    fn confirm(&mut self, index: usize, pid: Option<u32>, limit: Duration, name: &str) -> bool {
        let now = Instant::now();
        let Some(sample) = pid.and_then(proc_sample) else {
            return true;
        };
        if self.runnable.len() <= index {
            self.runnable.resize(index + 1, None);
        }
        let first = self.runnable[index];
        match judge(first, (now, sample), limit) {
            Verdict::Hung => true,
            Verdict::Watch => {
                if first.is_none() {
                    self.runnable[index] = Some((now, sample));
                }
                false
            }
            Verdict::Starved => {
                tracing::warn!(
                    process = name,
                    pid,
                    "silent past its hang limit but runnable and starved of the CPU: not hung"
                );
                self.runnable[index] = Some((now, sample));
                false
            }
        }
    }
}

impl Supervisor<'_> {
    /// The hang check of one poll: notes the beats that came in, then names
    /// the tick owner, or else any process the set waits on, if silent past
    /// its limit.
    pub(super) fn watch_hangs(&mut self) -> Result<()> {
        let Some(started) = self.run.started else {
            return Ok(());
        };
        let now = Instant::now();
        let clock = self.request.process.clock;
        let mut beats: Vec<Option<Beats>> = Vec::with_capacity(self.table.procs.len());
        for (i, p) in self.table.procs.iter().enumerate() {
            let watched = match (p.state.alive(), p.last_beat) {
                (true, Some(beat)) => {
                    let silent = self.health.hangs.silent(i, p.pid, &beat, now, started);
                    Some(Beats {
                        tick: beat.tick,
                        state: beat.state,
                        silent,
                        limit: self.request.set.hang_limit(&p.spec, clock),
                    })
                }
                _ => None,
            };
            beats.push(watched);
        }
        let Some(owner) = self.table.owner() else {
            return Ok(());
        };
        if let Some(at) = self.health.hangs.owner_hung_at {
            return self.owner_grace(owner, beats[owner].as_ref(), at, now);
        }
        if let Some(b) = beats[owner]
            && owner_hung(&b)
        {
            let (pid, name) = (
                self.table.procs[owner].pid,
                self.table.procs[owner].spec.name.clone(),
            );
            if self.health.hangs.confirm(owner, pid, b.limit, &name) {
                return self.on_owner_hung(owner, &b, now);
            }
            return Ok(());
        }
        if self.health.safe_stop.is_some() {
            // The run is ending in the safe state: the others wind down.
            return Ok(());
        }
        let hung: Vec<(usize, Beats)> = beats
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != owner)
            .filter_map(|(i, b)| b.map(|b| (i, b)))
            .filter(|(_, b)| process_hung(b, beats[owner].as_ref()))
            .collect();
        for (i, b) in hung {
            let (pid, name) = (
                self.table.procs[i].pid,
                self.table.procs[i].spec.name.clone(),
            );
            if self.health.hangs.confirm(i, pid, b.limit, &name) {
                self.on_hung(i, &b)?;
            }
        }
        Ok(())
    }

    /// The tick owner is hung: SAFE_STOP, which it handles when it resumes.
    fn on_owner_hung(&mut self, owner: usize, beats: &Beats, now: Instant) -> Result<()> {
        self.health.hangs.owner_hung_at = Some(now);
        let tick = self.current_tick();
        let p = &self.table.procs[owner];
        let name = p.spec.name.clone();
        let silent_ms = beats.silent.as_millis();
        tracing::error!(
            process = %name,
            pid = p.pid,
            silent_ms,
            limit_ms = beats.limit.as_millis(),
            tick,
            "process hung: the tick owner sent no heartbeat within its limit; safe stop"
        );
        self.health.deaths.push(DeathRecord {
            process: name.clone(),
            pid: p.pid,
            status: format!("hung: no heartbeat for {silent_ms} ms"),
            detected_by: DETECTED_BY_HEARTBEAT,
            tick,
            action: format!(
                "safe state and stop when it resumes; killed if still silent after {} s",
                OWNER_HANG_GRACE.as_secs()
            ),
        });
        if self.health.safe_stop.is_none() {
            self.health.safe_stop = Some(name);
            self.health.safe_stop_cause = Some("hung".to_owned());
            self.send_control(run_command::SAFE_STOP)?;
        }
        Ok(())
    }

    /// A hung tick owner that is still silent [`OWNER_HANG_GRACE`] after
    /// the SAFE_STOP is killed; one that beats again is ending the run.
    fn owner_grace(
        &mut self,
        owner: usize,
        beats: Option<&Beats>,
        hung_at: Instant,
        now: Instant,
    ) -> Result<()> {
        let resumed = beats.is_some_and(|b| b.silent < now.saturating_duration_since(hung_at));
        if resumed || now.saturating_duration_since(hung_at) < OWNER_HANG_GRACE {
            return Ok(());
        }
        let p = &mut self.table.procs[owner];
        if p.state.alive()
            && let Some(child) = p.child.as_mut()
        {
            tracing::error!(
                process = %p.spec.name,
                pid = p.pid,
                "the hung tick owner did not come back to end the run: killed"
            );
            let _ = child.kill();
        }
        Ok(())
    }

    /// After the tick owner's end every process is owed its run-complete
    /// frame: one still alive and silent past its limit is hung, and is
    /// killed so the run can end (no policy: the run is over). A logger
    /// stopped past its limit while the owner went on without it is the
    /// case this is for: its part then merges up to its last flush.
    pub(super) fn watch_hangs_after_run(&mut self) {
        let Some(started) = self.run.started else {
            return;
        };
        let now = Instant::now();
        let clock = self.request.process.clock;
        for i in 0..self.table.procs.len() {
            let (alive, pid, beat) = {
                let p = &self.table.procs[i];
                (p.state.alive(), p.pid, p.last_beat)
            };
            let Some(beat) = beat.filter(|_| alive) else {
                continue;
            };
            if self.table.procs[i].spec.role.owns_tick() || beat.state == process_state::DONE {
                continue;
            }
            let silent = self.health.hangs.silent(i, pid, &beat, now, started);
            let limit = self
                .request
                .set
                .hang_limit(&self.table.procs[i].spec, clock);
            let name = self.table.procs[i].spec.name.clone();
            if silent <= limit || !self.health.hangs.confirm(i, pid, limit, &name) {
                continue;
            }
            let tick = self.current_tick();
            let p = &mut self.table.procs[i];
            tracing::error!(
                process = %name,
                pid,
                silent_ms = silent.as_millis(),
                limit_ms = limit.as_millis(),
                last_tick = beat.tick,
                "process hung: no heartbeat within its limit after the run's end; killed"
            );
            if let Some(child) = p.child.as_mut() {
                let _ = child.kill();
            }
            self.health.deaths.push(DeathRecord {
                process: name,
                pid,
                status: format!("hung: no heartbeat for {} ms", silent.as_millis()),
                detected_by: DETECTED_BY_HEARTBEAT,
                tick,
                action: "killed after the run's end (not restarted)".to_owned(),
            });
        }
    }

    /// A process the set waits on is hung: killed, then its death policy.
    fn on_hung(&mut self, i: usize, beats: &Beats) -> Result<()> {
        let p = &mut self.table.procs[i];
        tracing::error!(
            process = %p.spec.name,
            pid = p.pid,
            silent_ms = beats.silent.as_millis(),
            limit_ms = beats.limit.as_millis(),
            last_tick = beats.tick,
            "process hung: no heartbeat within its limit while the set waits on it; killed"
        );
        if let Some(child) = p.child.as_mut() {
            let _ = child.kill();
        }
        self.on_death(i, DETECTED_BY_HEARTBEAT)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMIT: Duration = Duration::from_millis(250);

    fn beats(tick: u64, silent_ms: u64) -> Beats {
        Beats {
            tick,
            state: process_state::RUNNING,
            silent: Duration::from_millis(silent_ms),
            limit: LIMIT,
        }
    }

    #[test]
    fn a_silent_tick_owner_is_hung_and_a_beating_one_is_not() {
        assert!(owner_hung(&beats(100, 251)));
        assert!(!owner_hung(&beats(100, 250)));
        let done = Beats {
            state: process_state::DONE,
            ..beats(100, 10_000)
        };
        assert!(!owner_hung(&done), "a finished owner is not hung");
    }

    #[test]
    fn a_silent_process_is_hung_only_while_a_beating_owner_waits_on_it() {
        let owner = beats(100, 1);
        // Behind the owner and silent: the set waits on it.
        assert!(process_hung(&beats(100, 300), Some(&owner)));
        assert!(process_hung(&beats(99, 300), Some(&owner)));
        // Silent, but it has handled a tick the owner has not completed
        // (lockstep: the owner waits on someone else).
        assert!(!process_hung(&beats(101, 300), Some(&owner)));
        // Within its limit.
        assert!(!process_hung(&beats(90, 200), Some(&owner)));
        // The owner is silent too: it is the owner that is hung, not this.
        assert!(!process_hung(&beats(100, 300), Some(&beats(100, 300))));
        assert!(!process_hung(&beats(100, 300), None));
        // A process waiting for its first frame beats READY while idle.
        let ready = Beats {
            state: process_state::READY,
            ..beats(0, 300)
        };
        assert!(process_hung(&ready, Some(&owner)), "silent while ready");
        let done = Beats {
            state: process_state::DONE,
            ..beats(0, 300)
        };
        assert!(!process_hung(&done, Some(&owner)), "done");
    }

    #[test]
    fn a_stopped_or_sleeping_silent_process_is_hung_and_a_runnable_one_only_if_it_spins() {
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        let at = |state, cpu_ms| ProcSample {
            state,
            cpu: ms(cpu_ms),
        };
        assert_eq!(judge(None, (t0, at('T', 0)), LIMIT), Verdict::Hung);
        assert_eq!(judge(None, (t0, at('S', 0)), LIMIT), Verdict::Hung);
        // Runnable: watched for half a limit, then judged by its CPU time.
        let first = Some((t0, at('R', 1000)));
        assert_eq!(judge(None, (t0, at('R', 1000)), LIMIT), Verdict::Watch);
        assert_eq!(
            judge(first, (t0 + ms(100), at('R', 1090)), LIMIT),
            Verdict::Watch
        );
        assert_eq!(
            judge(first, (t0 + ms(130), at('R', 1120)), LIMIT),
            Verdict::Hung,
            "spins"
        );
        assert_eq!(
            judge(first, (t0 + ms(130), at('R', 1010)), LIMIT),
            Verdict::Starved
        );
        // Stopped after all.
        assert_eq!(
            judge(first, (t0 + ms(10), at('T', 1000)), LIMIT),
            Verdict::Hung
        );
    }

    #[test]
    fn proc_shows_a_sleeping_process_asleep_and_a_stopped_one_stopped() {
        use nix::sys::signal::{Signal, kill};
        use nix::unistd::Pid;
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .expect("sleep runs");
        let pid = child.id();
        let state_within = |want: char| {
            let deadline = Instant::now() + Duration::from_secs(10);
            loop {
                let state = proc_sample(pid).map(|s| s.state);
                if state == Some(want) || Instant::now() > deadline {
                    return state;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
        };
        assert_eq!(state_within('S'), Some('S'));
        let raw = i32::try_from(pid).expect("pid fits");
        kill(Pid::from_raw(raw), Signal::SIGSTOP).expect("stopped");
        assert_eq!(state_within('T'), Some('T'));
        let _ = child.kill();
        let _ = child.wait();
        assert_eq!(proc_sample(pid), None, "gone");
    }

    #[test]
    fn silence_counts_from_the_newest_beat_and_from_the_start_of_the_run_at_the_earliest() {
        let mut watch = HangWatch::default();
        let t0 = Instant::now();
        let beat = |counter| Heartbeat {
            counter,
            ..Heartbeat::default()
        };
        let ms = Duration::from_millis;
        assert_eq!(watch.silent(2, Some(7), &beat(1), t0, t0), ms(0));
        assert_eq!(
            watch.silent(2, Some(7), &beat(1), t0 + ms(300), t0),
            ms(300)
        );
        assert_eq!(watch.silent(2, Some(7), &beat(2), t0 + ms(310), t0), ms(0));
        // A restarted process (another pid) starts afresh.
        assert_eq!(watch.silent(2, Some(8), &beat(2), t0 + ms(400), t0), ms(0));
        // A beat from before the run counts from the run's start.
        assert_eq!(
            watch.silent(2, Some(8), &beat(2), t0 + ms(500), t0 + ms(450)),
            ms(50)
        );
    }
}
