//! Real-time settings of a rigstack process: CPU affinity, a SCHED_FIFO
//! priority and mlockall, requested per process, applied by the process to
//! itself at start, and verified for every thread from /proc.
//!
//! A process calls [`apply_and_check`] (or [`RealtimeArgs::apply_and_check`])
//! first thing in `main`, before it spawns threads, so that threads it starts
//! later inherit the settings. The supervisor calls [`inspect`] on each child
//! and [`verify`] against what it asked for, and puts the [`ProcessGrant`]
//! into the run summary.
//!
//! Everything here is Linux-only: it reads /proc and /sys.

use std::collections::BTreeSet;
use std::fmt;
use std::path::{Path, PathBuf};

use nix::sched::{CpuSet, sched_setaffinity};
use nix::sys::mman::{MlockAllFlags, mlockall};
use nix::unistd::Pid;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Highest SCHED_FIFO priority Linux accepts (`sched_get_priority_max`).
pub const FIFO_PRIORITY_MAX: u8 = 99;

/// What one process asks for. In a process-set file it is three keys of the
/// process's table: `cpu_affinity = [1]`, `sched_fifo_priority = 80`,
/// `mlockall = true`; every key is optional.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeRequest {
    /// CPUs every thread may run on; `None` leaves the affinity alone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu_affinity: Option<Vec<usize>>,
    /// SCHED_FIFO priority, 1..=99; `None` leaves the policy alone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sched_fifo_priority: Option<u8>,
    /// mlockall(MCL_CURRENT | MCL_FUTURE).
    #[serde(default)]
    pub mlockall: bool,
}

impl RealtimeRequest {
    /// True when nothing is asked for.
    pub fn is_empty(&self) -> bool {
        self.cpu_affinity.is_none() && self.sched_fifo_priority.is_none() && !self.mlockall
    }

    /// Checks the request against the CPUs this machine has online.
    pub fn validate(&self) -> Result<(), RealtimeError> {
        if self.cpu_affinity.is_none() {
            return self.validate_against(&[]);
        }
        self.validate_against(&online_cpus()?)
    }

    /// Checks the request against a given set of online CPUs (only consulted
    /// when `cpu_affinity` is set).
    pub fn validate_against(&self, online_cpus: &[usize]) -> Result<(), RealtimeError> {
        if let Some(priority) = self.sched_fifo_priority
            && !(1..=FIFO_PRIORITY_MAX).contains(&priority)
        {
            return Err(RealtimeError::InvalidRequest {
                field: "sched_fifo_priority",
                message: format!("{priority} is outside 1..={FIFO_PRIORITY_MAX}"),
            });
        }
        if let Some(cpus) = &self.cpu_affinity {
            if cpus.is_empty() {
                return Err(RealtimeError::InvalidRequest {
                    field: "cpu_affinity",
                    message: "the CPU list is empty (leave the key out to keep the affinity)"
                        .to_owned(),
                });
            }
            if let Some(cpu) = cpus.iter().find(|cpu| !online_cpus.contains(cpu)) {
                return Err(RealtimeError::InvalidRequest {
                    field: "cpu_affinity",
                    message: format!(
                        "CPU {cpu} is not online on this machine (online: {})",
                        format_cpu_list(online_cpus)
                    ),
                });
            }
        }
        Ok(())
    }

    /// The requested CPUs as a sorted set, duplicates dropped.
    fn cpu_set(&self) -> Option<Vec<usize>> {
        self.cpu_affinity.as_ref().map(|cpus| {
            cpus.iter()
                .copied()
                .collect::<BTreeSet<_>>()
                .into_iter()
                .collect()
        })
    }
}

/// What happens when a process did not get what it asked for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Enforcement {
    /// Rig mode: the process refuses to run.
    Require,
    /// Offline mode: the process warns and runs.
    Warn,
}

/// The outcome of applying one setting.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    NotRequested,
    Granted,
    /// The call that failed and its errno.
    Failed(String),
}

impl Outcome {
    fn failure(&self) -> Option<&str> {
        match self {
            Outcome::Failed(message) => Some(message),
            _ => None,
        }
    }
}

/// What [`apply`] did, per setting. A failure here is not fatal by itself:
/// [`verify`] decides from what the process actually has.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Applied {
    pub cpu_affinity: Outcome,
    pub sched_fifo_priority: Outcome,
    pub mlockall: Outcome,
}

impl Applied {
    /// One line per failed setting, naming the setting.
    pub fn failures(&self) -> Vec<String> {
        [
            ("cpu_affinity", &self.cpu_affinity),
            ("sched_fifo_priority", &self.sched_fifo_priority),
            ("mlockall", &self.mlockall),
        ]
        .into_iter()
        .filter_map(|(field, outcome)| outcome.failure().map(|m| format!("{field}: {m}")))
        .collect()
    }
}

/// A scheduling policy as the kernel reports it (stat field 41).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(into = "String", try_from = "String")]
pub enum Policy {
    Other,
    Fifo,
    RoundRobin,
    Batch,
    Idle,
    Deadline,
    /// A policy number this module does not know.
    Unknown(u32),
}

impl Policy {
    pub fn from_raw(raw: u32) -> Policy {
        match raw as i32 {
            libc::SCHED_OTHER => Policy::Other,
            libc::SCHED_FIFO => Policy::Fifo,
            libc::SCHED_RR => Policy::RoundRobin,
            libc::SCHED_BATCH => Policy::Batch,
            libc::SCHED_IDLE => Policy::Idle,
            6 => Policy::Deadline, // SCHED_DEADLINE: not in every libc target
            _ => Policy::Unknown(raw),
        }
    }
}

impl fmt::Display for Policy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Policy::Other => f.write_str("SCHED_OTHER"),
            Policy::Fifo => f.write_str("SCHED_FIFO"),
            Policy::RoundRobin => f.write_str("SCHED_RR"),
            Policy::Batch => f.write_str("SCHED_BATCH"),
            Policy::Idle => f.write_str("SCHED_IDLE"),
            Policy::Deadline => f.write_str("SCHED_DEADLINE"),
            Policy::Unknown(raw) => write!(f, "SCHED_{raw}"),
        }
    }
}

impl From<Policy> for String {
    fn from(policy: Policy) -> String {
        policy.to_string()
    }
}

impl TryFrom<String> for Policy {
    type Error = String;
    fn try_from(name: String) -> Result<Policy, String> {
        Ok(match name.as_str() {
            "SCHED_OTHER" => Policy::Other,
            "SCHED_FIFO" => Policy::Fifo,
            "SCHED_RR" => Policy::RoundRobin,
            "SCHED_BATCH" => Policy::Batch,
            "SCHED_IDLE" => Policy::Idle,
            "SCHED_DEADLINE" => Policy::Deadline,
            other => match other.strip_prefix("SCHED_").map(str::parse) {
                Some(Ok(raw)) => Policy::Unknown(raw),
                _ => return Err(format!("unknown scheduling policy {other:?}")),
            },
        })
    }
}

/// One thread's settings as the kernel has them.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ThreadGrant {
    pub tid: u32,
    /// The thread's comm name (at most 15 bytes).
    pub name: String,
    pub policy: Policy,
    /// rt_priority: 1..=99 under SCHED_FIFO/RR, 0 otherwise.
    pub priority: u32,
    pub cpus: Vec<usize>,
}

/// A process's settings as the kernel has them, for the run summary and
/// `rig ctl status`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ProcessGrant {
    pub pid: u32,
    pub threads: Vec<ThreadGrant>,
    /// VmLck covers all of VmRSS: what mlockall(MCL_CURRENT) leaves.
    pub mlocked: bool,
    pub vm_locked_kb: u64,
    pub vm_rss_kb: u64,
}

impl fmt::Display for ProcessGrant {
    /// One line: the settings the threads share (or each distinct one), and
    /// the memory lock.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut groups: Vec<(Policy, u32, &[usize], usize)> = Vec::new();
        for t in &self.threads {
            match groups
                .iter_mut()
                .find(|(p, prio, cpus, _)| *p == t.policy && *prio == t.priority && *cpus == t.cpus)
            {
                Some(group) => group.3 += 1,
                None => groups.push((t.policy, t.priority, &t.cpus, 1)),
            }
        }
        write!(f, "pid {}: ", self.pid)?;
        for (i, (policy, priority, cpus, count)) in groups.iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            let plural = if *count == 1 { "" } else { "s" };
            write!(f, "{count} thread{plural} {policy}")?;
            if *priority > 0 {
                write!(f, "/{priority}")?;
            }
            write!(f, " on CPUs {}", format_cpu_list(cpus))?;
        }
        let lock = if self.mlocked {
            "mlocked"
        } else {
            "not mlocked"
        };
        write!(
            f,
            "; {lock} (VmLck {} kB of VmRSS {} kB)",
            self.vm_locked_kb, self.vm_rss_kb
        )
    }
}

/// Whether a process has what it asked for.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Verdict {
    pub ok: bool,
    /// One line per thread and setting that differs, or for the memory lock.
    pub problems: Vec<String>,
}

#[derive(Debug, Error)]
pub enum RealtimeError {
    #[error("real-time request: `{field}`: {message}")]
    InvalidRequest {
        field: &'static str,
        message: String,
    },
    /// No /proc/PID, or the process has exited and is a zombie.
    #[error("process {pid} does not exist or has exited (no /proc/{pid}, or a zombie)")]
    NoSuchProcess { pid: u32 },
    #[error("reading {}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: field `{field}`: {message}", path.display())]
    Parse {
        path: PathBuf,
        field: &'static str,
        message: String,
    },
    #[error("process {pid} did not get its real-time settings: {}", problems.join("; "))]
    NotGranted { pid: u32, problems: Vec<String> },
}

/// Applies `request` to the calling process: affinity and SCHED_FIFO to
/// every thread it has now (threads started later inherit them from their
/// creator), then mlockall. Only an invalid request is an error; a call the
/// kernel refuses is recorded in [`Applied`].
pub fn apply(request: &RealtimeRequest) -> Result<Applied, RealtimeError> {
    request.validate()?;
    let tids = self_tids()?;

    let cpu_affinity = match request.cpu_set() {
        None => Outcome::NotRequested,
        Some(cpus) => set_affinity(&tids, &cpus),
    };
    // Lock memory before raising the priority, so the page faults of
    // MCL_CURRENT do not run at SCHED_FIFO.
    let mlockall_outcome = if request.mlockall {
        match mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE) {
            Ok(()) => Outcome::Granted,
            Err(errno) => Outcome::Failed(format!(
                "mlockall(MCL_CURRENT | MCL_FUTURE): {errno} ({})",
                errno.desc()
            )),
        }
    } else {
        Outcome::NotRequested
    };
    let sched_fifo_priority = match request.sched_fifo_priority {
        None => Outcome::NotRequested,
        Some(priority) => set_fifo(&tids, priority),
    };
    Ok(Applied {
        cpu_affinity,
        sched_fifo_priority,
        mlockall: mlockall_outcome,
    })
}

fn set_affinity(tids: &[u32], cpus: &[usize]) -> Outcome {
    let mut set = CpuSet::new();
    for &cpu in cpus {
        if let Err(errno) = set.set(cpu) {
            return Outcome::Failed(format!("CPU {cpu} does not fit a cpu_set_t: {errno}"));
        }
    }
    for &tid in tids {
        if let Err(errno) = sched_setaffinity(Pid::from_raw(tid as i32), &set) {
            // A thread that exited since we listed it is no failure.
            if errno == nix::errno::Errno::ESRCH {
                continue;
            }
            return Outcome::Failed(format!(
                "sched_setaffinity(tid {tid}, CPUs {}): {errno} ({})",
                format_cpu_list(cpus),
                errno.desc()
            ));
        }
    }
    Outcome::Granted
}

fn set_fifo(tids: &[u32], priority: u8) -> Outcome {
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    for &tid in tids {
        // SAFETY: plain syscall wrapper; `param` outlives the call. On Linux
        // a tid addresses one thread.
        let rc = unsafe { libc::sched_setscheduler(tid as i32, libc::SCHED_FIFO, &param) };
        if rc != 0 {
            let errno = nix::errno::Errno::last();
            if errno == nix::errno::Errno::ESRCH {
                continue;
            }
            return Outcome::Failed(format!(
                "sched_setscheduler(tid {tid}, SCHED_FIFO, {priority}): {errno} ({})",
                errno.desc()
            ));
        }
    }
    Outcome::Granted
}

fn self_tids() -> Result<Vec<u32>, RealtimeError> {
    let pid = std::process::id();
    let task_dir = PathBuf::from(format!("/proc/{pid}/task"));
    let entries = std::fs::read_dir(&task_dir).map_err(|source| RealtimeError::Read {
        path: task_dir.clone(),
        source,
    })?;
    let mut tids = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|source| RealtimeError::Read {
            path: task_dir.clone(),
            source,
        })?;
        if let Some(tid) = entry.file_name().to_str().and_then(|s| s.parse().ok()) {
            tids.push(tid);
        }
    }
    // The caller first: it is the one whose settings later threads inherit.
    let me = nix::unistd::gettid().as_raw() as u32;
    tids.sort_by_key(|&tid| tid != me);
    Ok(tids)
}

/// Reads the settings of every thread of `pid` and its memory lock from
/// /proc. Works on any process this one may read /proc of, including itself.
pub fn inspect(pid: u32) -> Result<ProcessGrant, RealtimeError> {
    let proc_dir = PathBuf::from(format!("/proc/{pid}"));
    let task_dir = proc_dir.join("task");
    let entries = match std::fs::read_dir(&task_dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(RealtimeError::NoSuchProcess { pid });
        }
        Err(source) => {
            return Err(RealtimeError::Read {
                path: task_dir,
                source,
            });
        }
    };
    let mut tids: Vec<u32> = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|source| RealtimeError::Read {
            path: task_dir.clone(),
            source,
        })?;
        if let Some(tid) = entry.file_name().to_str().and_then(|s| s.parse().ok()) {
            tids.push(tid);
        }
    }
    tids.sort_unstable();

    let mut threads = Vec::with_capacity(tids.len());
    for tid in tids {
        let dir = task_dir.join(tid.to_string());
        // A thread may exit between the listing and the read: skip it.
        let Some(stat_text) = read_if_exists(&dir.join("stat"))? else {
            continue;
        };
        let Some(status_text) = read_if_exists(&dir.join("status"))? else {
            continue;
        };
        let stat = parse_stat(&dir.join("stat"), &stat_text)?;
        let status_path = dir.join("status");
        let cpus_text = status_field(&status_path, &status_text, "Cpus_allowed_list")?;
        let cpus = parse_cpu_list(cpus_text).map_err(|message| RealtimeError::Parse {
            path: status_path.clone(),
            field: "Cpus_allowed_list",
            message,
        })?;
        threads.push(ThreadGrant {
            tid,
            name: stat.name,
            policy: Policy::from_raw(stat.policy),
            priority: stat.rt_priority,
            cpus,
        });
    }
    let status_path = proc_dir.join("status");
    let Some(status_text) = read_if_exists(&status_path)? else {
        return Err(RealtimeError::NoSuchProcess { pid });
    };
    // A zombie keeps its /proc entry but has no memory (and no Vm* fields).
    let zombie = status_field(&status_path, &status_text, "State")?.starts_with('Z');
    if threads.is_empty() || zombie {
        return Err(RealtimeError::NoSuchProcess { pid });
    }
    let vm_locked_kb = status_kb(&status_path, &status_text, "VmLck")?;
    let vm_rss_kb = status_kb(&status_path, &status_text, "VmRSS")?;
    Ok(ProcessGrant {
        pid,
        threads,
        mlocked: is_mlocked(vm_locked_kb, vm_rss_kb),
        vm_locked_kb,
        vm_rss_kb,
    })
}

/// After mlockall(MCL_CURRENT) every mapping is locked and faulted in, so
/// VmLck (the size of the locked mappings) is at least VmRSS; it may exceed
/// it, since PROT_NONE reservations count as locked but are never resident.
/// No other field of /proc/PID/status says more (VmPin is for pinned pages).
/// The slack allows for pages that turn resident between the two reads of
/// the same file (none, in practice) and for the few special mappings
/// mlockall skips.
fn is_mlocked(vm_locked_kb: u64, vm_rss_kb: u64) -> bool {
    const SLACK_KB: u64 = 256;
    vm_locked_kb > 0 && vm_locked_kb + SLACK_KB >= vm_rss_kb
}

fn read_if_exists(path: &Path) -> Result<Option<String>, RealtimeError> {
    match std::fs::read_to_string(path) {
        Ok(text) => Ok(Some(text)),
        // ESRCH shows up when the task is reaped while being read.
        Err(e)
            if e.kind() == std::io::ErrorKind::NotFound
                || e.raw_os_error() == Some(libc::ESRCH) =>
        {
            Ok(None)
        }
        Err(source) => Err(RealtimeError::Read {
            path: path.to_owned(),
            source,
        }),
    }
}

struct Stat {
    name: String,
    rt_priority: u32,
    policy: u32,
}

/// Fields of /proc/PID/task/TID/stat: 2 (comm, in parentheses, may hold
/// spaces and parentheses itself), 40 rt_priority, 41 policy.
fn parse_stat(path: &Path, text: &str) -> Result<Stat, RealtimeError> {
    let parse_error = |field, message: String| RealtimeError::Parse {
        path: path.to_owned(),
        field,
        message,
    };
    let open = text.find('(');
    let close = text.rfind(')');
    let (Some(open), Some(close)) = (open, close) else {
        return Err(parse_error("comm", "no parenthesised comm".to_owned()));
    };
    if close < open {
        return Err(parse_error("comm", "unbalanced parentheses".to_owned()));
    }
    let name = text[open + 1..close].to_owned();
    // After the comm come fields 3, 4, ...
    let rest: Vec<&str> = text[close + 1..].split_whitespace().collect();
    let field = |number: usize, name: &'static str| -> Result<u32, RealtimeError> {
        let raw = rest.get(number - 3).ok_or_else(|| {
            parse_error(
                name,
                format!("missing (the file has {} fields)", rest.len() + 2),
            )
        })?;
        raw.parse()
            .map_err(|e| parse_error(name, format!("{raw:?} is not a number: {e}")))
    };
    Ok(Stat {
        name,
        rt_priority: field(40, "rt_priority")?,
        policy: field(41, "policy")?,
    })
}

fn status_field<'a>(
    path: &Path,
    text: &'a str,
    key: &'static str,
) -> Result<&'a str, RealtimeError> {
    text.lines()
        .find_map(|line| {
            let (k, v) = line.split_once(':')?;
            (k == key).then(|| v.trim())
        })
        .ok_or_else(|| RealtimeError::Parse {
            path: path.to_owned(),
            field: key,
            message: "missing".to_owned(),
        })
}

/// A `kB` field of /proc/PID/status, e.g. `VmLck:` then a tab and `1234 kB`.
fn status_kb(path: &Path, text: &str, key: &'static str) -> Result<u64, RealtimeError> {
    let value = status_field(path, text, key)?;
    value
        .strip_suffix("kB")
        .map(str::trim)
        .and_then(|n| n.parse().ok())
        .ok_or_else(|| RealtimeError::Parse {
            path: path.to_owned(),
            field: key,
            message: format!("{value:?} is not `<n> kB`"),
        })
}

/// The kernel's CPU list format: `0-3,5,7-8`.
pub fn parse_cpu_list(text: &str) -> Result<Vec<usize>, String> {
    let mut cpus = BTreeSet::new();
    for part in text.trim().split(',').filter(|p| !p.is_empty()) {
        let number = |s: &str| {
            s.trim()
                .parse::<usize>()
                .map_err(|e| format!("{s:?} in {text:?} is not a CPU number: {e}"))
        };
        match part.split_once('-') {
            Some((from, to)) => {
                let (from, to) = (number(from)?, number(to)?);
                if from > to {
                    return Err(format!("range {part:?} in {text:?} runs backwards"));
                }
                cpus.extend(from..=to);
            }
            None => {
                cpus.insert(number(part)?);
            }
        }
    }
    if cpus.is_empty() {
        return Err(format!("{text:?} lists no CPU"));
    }
    Ok(cpus.into_iter().collect())
}

/// The inverse of [`parse_cpu_list`] for a sorted list.
pub fn format_cpu_list(cpus: &[usize]) -> String {
    let mut parts: Vec<String> = Vec::new();
    let mut i = 0;
    while i < cpus.len() {
        let start = cpus[i];
        let mut end = start;
        while i + 1 < cpus.len() && cpus[i + 1] == end + 1 {
            i += 1;
            end = cpus[i];
        }
        parts.push(if end == start {
            start.to_string()
        } else {
            format!("{start}-{end}")
        });
        i += 1;
    }
    parts.join(",")
}

/// The CPUs this machine has online (/sys/devices/system/cpu/online).
pub fn online_cpus() -> Result<Vec<usize>, RealtimeError> {
    let path = Path::new("/sys/devices/system/cpu/online");
    let text = std::fs::read_to_string(path).map_err(|source| RealtimeError::Read {
        path: path.to_owned(),
        source,
    })?;
    parse_cpu_list(&text).map_err(|message| RealtimeError::Parse {
        path: path.to_owned(),
        field: "online",
        message,
    })
}

/// Compares what every thread of the process has with what was asked for.
/// Settings that were not asked for are not checked.
pub fn verify(request: &RealtimeRequest, grant: &ProcessGrant) -> Verdict {
    let mut problems = Vec::new();
    let wanted_cpus = request.cpu_set();
    for t in &grant.threads {
        if let Some(priority) = request.sched_fifo_priority
            && (t.policy != Policy::Fifo || t.priority != u32::from(priority))
        {
            problems.push(format!(
                "thread {} ({}): sched_fifo_priority: has {}/{}, wanted SCHED_FIFO/{priority}",
                t.tid, t.name, t.policy, t.priority
            ));
        }
        if let Some(cpus) = &wanted_cpus
            && &t.cpus != cpus
        {
            problems.push(format!(
                "thread {} ({}): cpu_affinity: runs on CPUs {}, wanted {}",
                t.tid,
                t.name,
                format_cpu_list(&t.cpus),
                format_cpu_list(cpus)
            ));
        }
    }
    if request.mlockall && !grant.mlocked {
        problems.push(format!(
            "process {}: mlockall: VmLck {} kB does not cover VmRSS {} kB",
            grant.pid, grant.vm_locked_kb, grant.vm_rss_kb
        ));
    }
    Verdict {
        ok: problems.is_empty(),
        problems,
    }
}

/// Applies `request` to this process, reads back what every thread got and
/// verifies it. With [`Enforcement::Require`] a shortfall is an error (the
/// process must then refuse to run); with [`Enforcement::Warn`] each problem
/// is a warning and the grant is returned. Logs the grant either way.
pub fn apply_and_check(
    request: &RealtimeRequest,
    enforcement: Enforcement,
) -> Result<ProcessGrant, RealtimeError> {
    let applied = apply(request)?;
    let grant = inspect(std::process::id())?;
    let verdict = verify(request, &grant);
    judge(&applied, grant, verdict, enforcement)
}

/// The decision of [`apply_and_check`], apart from the syscalls.
fn judge(
    applied: &Applied,
    grant: ProcessGrant,
    verdict: Verdict,
    enforcement: Enforcement,
) -> Result<ProcessGrant, RealtimeError> {
    // The failed call says why (EPERM, ENOMEM, ...); the verdict says what
    // the threads ended up with. Report both.
    let mut problems = applied.failures();
    problems.extend(verdict.problems);
    if problems.is_empty() {
        tracing::info!(grant = %grant, "real-time settings granted");
        return Ok(grant);
    }
    match enforcement {
        Enforcement::Require => {
            tracing::error!(grant = %grant, "real-time settings not granted");
            Err(RealtimeError::NotGranted {
                pid: grant.pid,
                problems,
            })
        }
        Enforcement::Warn => {
            for problem in &problems {
                tracing::warn!(problem = %problem, "real-time setting not granted");
            }
            tracing::info!(grant = %grant, "real-time settings granted (partly)");
            Ok(grant)
        }
    }
}

/// The real-time options every service takes; the supervisor passes them
/// on with [`RealtimeArgs::to_args`].
#[derive(Debug, Clone, Default, PartialEq, Eq, clap::Args)]
pub struct RealtimeArgs {
    /// Pin every thread to these CPUs (comma-separated, e.g. 1 or 0,1).
    #[arg(long = "rt-cpus", value_name = "CPU,...", value_delimiter = ',')]
    pub rt_cpus: Vec<usize>,
    /// Run every thread under SCHED_FIFO at this priority (1-99).
    #[arg(
        long = "rt-fifo-priority",
        value_name = "PRIORITY",
        value_parser = clap::value_parser!(u8).range(1..=i64::from(FIFO_PRIORITY_MAX))
    )]
    pub rt_fifo_priority: Option<u8>,
    /// Lock all current and future memory (mlockall).
    #[arg(long = "rt-mlockall")]
    pub rt_mlockall: bool,
    /// Refuse to run without the settings (rig mode); otherwise only warn.
    #[arg(long = "rt-require")]
    pub rt_require: bool,
}

impl RealtimeArgs {
    pub fn new(request: &RealtimeRequest, enforcement: Enforcement) -> Self {
        RealtimeArgs {
            rt_cpus: request.cpu_set().unwrap_or_default(),
            rt_fifo_priority: request.sched_fifo_priority,
            rt_mlockall: request.mlockall,
            rt_require: enforcement == Enforcement::Require,
        }
    }

    pub fn request(&self) -> RealtimeRequest {
        RealtimeRequest {
            cpu_affinity: (!self.rt_cpus.is_empty()).then(|| self.rt_cpus.clone()),
            sched_fifo_priority: self.rt_fifo_priority,
            mlockall: self.rt_mlockall,
        }
    }

    pub fn enforcement(&self) -> Enforcement {
        if self.rt_require {
            Enforcement::Require
        } else {
            Enforcement::Warn
        }
    }

    /// The options as a command line; empty when nothing is asked for.
    pub fn to_args(&self) -> Vec<String> {
        let mut out = Vec::new();
        if !self.rt_cpus.is_empty() {
            out.push("--rt-cpus".to_owned());
            out.push(
                self.rt_cpus
                    .iter()
                    .map(usize::to_string)
                    .collect::<Vec<_>>()
                    .join(","),
            );
        }
        if let Some(priority) = self.rt_fifo_priority {
            out.push("--rt-fifo-priority".to_owned());
            out.push(priority.to_string());
        }
        if self.rt_mlockall {
            out.push("--rt-mlockall".to_owned());
        }
        if self.rt_require {
            out.push("--rt-require".to_owned());
        }
        out
    }

    /// [`apply_and_check`] with these options.
    pub fn apply_and_check(&self) -> Result<ProcessGrant, RealtimeError> {
        apply_and_check(&self.request(), self.enforcement())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    fn thread(tid: u32, name: &str, policy: Policy, priority: u32, cpus: &[usize]) -> ThreadGrant {
        ThreadGrant {
            tid,
            name: name.to_owned(),
            policy,
            priority,
            cpus: cpus.to_vec(),
        }
    }

    fn full_request() -> RealtimeRequest {
        RealtimeRequest {
            cpu_affinity: Some(vec![1]),
            sched_fifo_priority: Some(80),
            mlockall: true,
        }
    }

    fn granted() -> ProcessGrant {
        ProcessGrant {
            pid: 42,
            threads: vec![
                thread(42, "rig-emulator", Policy::Fifo, 80, &[1]),
                thread(43, "writer", Policy::Fifo, 80, &[1]),
            ],
            mlocked: true,
            vm_locked_kb: 9000,
            vm_rss_kb: 8000,
        }
    }

    #[test]
    fn the_process_set_keys_deserialize_into_a_request() {
        let request: RealtimeRequest =
            toml::from_str("cpu_affinity = [1]\nsched_fifo_priority = 80\nmlockall = true\n")
                .expect("valid keys");
        assert_eq!(request, full_request());
        let empty: RealtimeRequest = toml::from_str("").expect("every key is optional");
        assert!(empty.is_empty());
    }

    #[test]
    fn a_misspelt_key_is_refused_by_name() {
        let err = toml::from_str::<RealtimeRequest>("cpu_afinity = [1]\n").unwrap_err();
        assert!(err.to_string().contains("cpu_afinity"), "{err}");
    }

    #[test]
    fn validation_errors_name_the_field() {
        let online = [0, 1];
        let cases = [
            (
                RealtimeRequest {
                    sched_fifo_priority: Some(0),
                    ..Default::default()
                },
                "sched_fifo_priority",
            ),
            (
                RealtimeRequest {
                    sched_fifo_priority: Some(100),
                    ..Default::default()
                },
                "sched_fifo_priority",
            ),
            (
                RealtimeRequest {
                    cpu_affinity: Some(vec![]),
                    ..Default::default()
                },
                "cpu_affinity",
            ),
            (
                RealtimeRequest {
                    cpu_affinity: Some(vec![0, 2]),
                    ..Default::default()
                },
                "cpu_affinity",
            ),
        ];
        for (request, field) in cases {
            match request.validate_against(&online) {
                Err(RealtimeError::InvalidRequest { field: got, .. }) => {
                    assert_eq!(got, field, "{request:?}")
                }
                other => panic!("{request:?} gave {other:?}"),
            }
        }
        assert!(full_request().validate_against(&online).is_ok());
        assert!(RealtimeRequest::default().validate_against(&[]).is_ok());
    }

    #[test]
    fn verify_accepts_a_process_that_has_everything_it_asked_for() {
        let verdict = verify(&full_request(), &granted());
        assert!(verdict.ok, "{:?}", verdict.problems);
        assert!(verdict.problems.is_empty());
    }

    #[test]
    fn verify_names_each_thread_and_setting_that_differs() {
        let mut grant = granted();
        grant.threads[1] = thread(43, "writer", Policy::Other, 0, &[0, 1]);
        grant.mlocked = false;
        let verdict = verify(&full_request(), &grant);
        assert!(!verdict.ok);
        assert_eq!(verdict.problems.len(), 3, "{:?}", verdict.problems);
        assert!(verdict.problems[0].contains("thread 43 (writer)"));
        assert!(verdict.problems[0].contains("sched_fifo_priority"));
        assert!(verdict.problems[0].contains("SCHED_OTHER"));
        assert!(verdict.problems[1].contains("thread 43 (writer)"));
        assert!(verdict.problems[1].contains("cpu_affinity"));
        assert!(verdict.problems[2].contains("mlockall"));
        assert!(verdict.problems.iter().all(|p| !p.contains("thread 42")));
    }

    #[test]
    fn verify_flags_a_wrong_fifo_priority() {
        let mut grant = granted();
        grant.threads[0].priority = 10;
        let verdict = verify(&full_request(), &grant);
        assert!(!verdict.ok);
        assert!(verdict.problems[0].contains("thread 42 (rig-emulator)"));
        assert!(verdict.problems[0].contains("SCHED_FIFO/10"));
    }

    #[test]
    fn verify_checks_nothing_that_was_not_asked_for() {
        let mut grant = granted();
        grant.threads[0] = thread(42, "main", Policy::Other, 0, &[0, 1]);
        grant.mlocked = false;
        assert!(verify(&RealtimeRequest::default(), &grant).ok);
    }

    #[test]
    fn require_turns_a_shortfall_into_an_error_and_warn_returns_the_grant() {
        let applied = Applied {
            cpu_affinity: Outcome::Granted,
            sched_fifo_priority: Outcome::Failed("sched_setscheduler: EPERM".to_owned()),
            mlockall: Outcome::NotRequested,
        };
        let verdict = Verdict {
            ok: false,
            problems: vec!["thread 42 (main): sched_fifo_priority: ...".to_owned()],
        };
        match judge(&applied, granted(), verdict.clone(), Enforcement::Require) {
            Err(RealtimeError::NotGranted { pid, problems }) => {
                assert_eq!(pid, 42);
                assert_eq!(problems.len(), 2);
                assert!(problems[0].starts_with("sched_fifo_priority: "));
                assert!(problems[0].contains("EPERM"));
            }
            other => panic!("{other:?}"),
        }
        let grant = judge(&applied, granted(), verdict, Enforcement::Warn).expect("warn runs");
        assert_eq!(grant, granted());
    }

    #[test]
    fn stat_fields_are_read_past_a_comm_with_spaces_and_parentheses() {
        let mut fields: Vec<String> = (3..=52).map(|n| n.to_string()).collect();
        fields[40 - 3] = "80".to_owned();
        fields[41 - 3] = "1".to_owned();
        let text = format!("1234 (a (b) c) {}\n", fields.join(" "));
        let stat = parse_stat(Path::new("stat"), &text).expect("parses");
        assert_eq!(stat.name, "a (b) c");
        assert_eq!(stat.rt_priority, 80);
        assert_eq!(stat.policy, 1);
    }

    #[test]
    fn a_short_stat_is_an_error_naming_the_file_and_the_field() {
        let err = parse_stat(Path::new("/proc/1/task/1/stat"), "1 (x) S 0 0").err();
        let message = err.map(|e| e.to_string()).unwrap_or_default();
        assert!(message.contains("/proc/1/task/1/stat"), "{message}");
        assert!(message.contains("rt_priority"), "{message}");
    }

    #[test]
    fn a_bad_status_field_is_an_error_naming_the_file_and_the_field() {
        let path = Path::new("/proc/7/status");
        let err = status_kb(path, "VmLck:\tlots\n", "VmLck").unwrap_err();
        assert!(err.to_string().contains("/proc/7/status"), "{err}");
        assert!(err.to_string().contains("VmLck"), "{err}");
        let err = status_kb(path, "VmRSS:\t 10 kB\n", "VmLck").unwrap_err();
        assert!(err.to_string().contains("`VmLck`: missing"), "{err}");
        assert_eq!(
            status_kb(path, "VmLck:\t     1234 kB\n", "VmLck").ok(),
            Some(1234)
        );
    }

    #[test]
    fn cpu_lists_parse_and_format_in_the_kernel_format() {
        assert_eq!(parse_cpu_list("0-3,5,7-8\n"), Ok(vec![0, 1, 2, 3, 5, 7, 8]));
        assert_eq!(parse_cpu_list("1"), Ok(vec![1]));
        assert!(parse_cpu_list("").is_err());
        assert!(parse_cpu_list("3-1").is_err());
        assert!(parse_cpu_list("a").is_err());
        assert_eq!(format_cpu_list(&[0, 1, 2, 3, 5, 7, 8]), "0-3,5,7-8");
        assert_eq!(format_cpu_list(&[1]), "1");
    }

    #[test]
    fn mlocked_needs_the_lock_to_cover_the_resident_set() {
        assert!(is_mlocked(70_000, 9_000)); // PROT_NONE reservations count as locked
        assert!(is_mlocked(9_000, 9_100));
        assert!(!is_mlocked(0, 9_000));
        assert!(!is_mlocked(64, 9_000)); // one mlock()ed buffer is not mlockall
    }

    #[test]
    fn a_grant_serializes_small_with_policy_names() {
        let json = serde_json::to_value(granted()).expect("serializes");
        assert_eq!(json["threads"][0]["policy"], "SCHED_FIFO");
        assert_eq!(json["threads"][0]["cpus"], serde_json::json!([1]));
        assert_eq!(json["mlocked"], true);
        let back: ProcessGrant = serde_json::from_value(json).expect("round trip");
        assert_eq!(back, granted());
        assert_eq!(
            granted().to_string(),
            "pid 42: 2 threads SCHED_FIFO/80 on CPUs 1; mlocked (VmLck 9000 kB of VmRSS 8000 kB)"
        );
    }

    /// How a process-set entry embeds the request: flattened into its table.
    /// serde ignores the inner `deny_unknown_fields` under `flatten`, so the
    /// entry itself must deny unknown fields for a typo to be caught.
    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct ProcessEntry {
        #[allow(dead_code)]
        binary: String,
        #[serde(flatten)]
        realtime: RealtimeRequest,
    }

    #[test]
    fn a_process_entry_flattening_the_request_reads_the_keys_and_refuses_a_typo() {
        let entry: ProcessEntry = toml::from_str(
            "binary = \"rig-emulator\"\ncpu_affinity = [1]\nsched_fifo_priority = 80\nmlockall = true\n",
        )
        .expect("valid entry");
        assert_eq!(entry.realtime, full_request());
        let err =
            toml::from_str::<ProcessEntry>("binary = \"x\"\ncpu_afinity = [1]\n").unwrap_err();
        assert!(err.to_string().contains("cpu_afinity"), "{err}");
    }

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        rt: RealtimeArgs,
    }

    #[test]
    fn realtime_args_give_the_request_and_round_trip_through_to_args() {
        let cli = Cli::try_parse_from([
            "svc",
            "--rt-cpus",
            "1",
            "--rt-fifo-priority",
            "80",
            "--rt-mlockall",
            "--rt-require",
        ])
        .expect("parses");
        assert_eq!(cli.rt.request(), full_request());
        assert_eq!(cli.rt.enforcement(), Enforcement::Require);
        let args = cli.rt.to_args();
        let again =
            Cli::try_parse_from(std::iter::once("svc".to_owned()).chain(args)).expect("parses");
        assert_eq!(again.rt, cli.rt);
        assert_eq!(
            RealtimeArgs::new(&full_request(), Enforcement::Require),
            cli.rt
        );

        let none = Cli::try_parse_from(["svc"]).expect("parses");
        assert!(none.rt.request().is_empty());
        assert_eq!(none.rt.enforcement(), Enforcement::Warn);
        assert!(none.rt.to_args().is_empty());

        let two = Cli::try_parse_from(["svc", "--rt-cpus", "0,1"]).expect("parses");
        assert_eq!(two.rt.request().cpu_affinity, Some(vec![0, 1]));
    }

    #[test]
    fn realtime_args_refuse_a_priority_outside_1_to_99() {
        for bad in ["0", "100"] {
            let err = Cli::try_parse_from(["svc", "--rt-fifo-priority", bad]).unwrap_err();
            assert!(err.to_string().contains("--rt-fifo-priority"), "{err}");
        }
    }
}
